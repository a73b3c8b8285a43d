"""Reports of ``validate``: report.json (design.md §7), report.md and report.html.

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
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import platform
import re
import socket
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs.exr import atomic_write, read_exr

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

#: the error on the chart's y axis
REPORT_METRIC = "delta_e2000_mean"

#: error map → (EXR layer, colour-bar maximum, what the values are, unit)
MAP_SCALES = {
    "delta_e": (
        "delta_e",
        10.0,
        "ΔE2000",
        "CIEDE2000 colour difference (ΔE units: ≈ 1 just noticeable, ≥ 10 obviously different)",
    ),
    "flip": ("flip", 1.0, "ꟻLIP", "HDR-ꟻLIP perceptual error (0 = identical, 1 = maximal)"),
}
#: colour map of every error map (perceptually uniform, black = no error)
MAP_CMAP = "magma"
#: embedded images are downsampled (nearest) to at most this many pixels on
#: the long side; the full-size PNGs and the EXRs are linked beside them
MAX_EMBEDDED_SIDE = 640

_METRIC_LABEL = {"delta_e2000_mean": "mean ΔE2000", "flip_mean": "mean ꟻLIP", "rmse": "RMSE"}


# ----------------------------------------------------------------- provenance


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def provenance(command: str, variant: str) -> dict[str, Any]:
    """report.json's ``provenance``: what made the report, where and when.

    ``command`` is the command line (or the API call) that ran; ``created``
    is an ISO 8601 time with its UTC offset.
    """
    import drjit as dr
    import mitsuba as mi

    from .. import LIBLLVM_PATH, __version__

    return {
        "command": command,
        "created": datetime.now(timezone.utc).astimezone().isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "cpu": _cpu_name(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "localillum_version": __version__,
        "mitsuba_version": mi.__version__,
        "drjit_version": dr.__version__,
        "variant": variant,
        "libllvm": LIBLLVM_PATH,
    }


def scene_provenance(loaded, seed: int) -> dict[str, Any]:
    """Per-scene provenance keys of report.json: ``content_hash`` (what the
    reference cache keys on), ``seed``, and ``path`` (the XML file, or None)."""
    src = loaded.source
    path = None
    if src.kind == "xml":
        path = str(Path(src.label).resolve()) if Path(src.label).exists() else src.label
    return {
        "content_hash": loaded.content_hash(),
        "seed": int(seed),
        "path": path,
        "defines": dict(getattr(src, "defines", {}) or {}),
    }


# ----------------------------------------------------------------- files


def _atomic_text(path: Path, text: str) -> None:
    atomic_write(path, text)


def _atomic_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, data)


def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


def _shrink(a: np.ndarray, max_side: int = MAX_EMBEDDED_SIDE) -> np.ndarray:
    """Nearest-neighbour downsample to at most ``max_side`` (no blur of errors)."""
    h, w = a.shape[:2]
    step = math.ceil(max(h, w) / max_side)
    return a[::step, ::step] if step > 1 else a


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-._" else "_" for c in label)


# ----------------------------------------------------------------- the chart


def _timing(r: dict) -> tuple[float, float, float, int | None]:
    """(median, min, max) seconds and the number of runs of a result."""
    t = r.get("timing") or {}
    med = float(t.get("median_s", r["time_s"]))
    return med, float(t.get("min_s", med)), float(t.get("max_s", med)), t.get("runs")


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
    "narrow": ((4.6, 4.8), (0.17, 0.33, 0.79, 0.6), 2),
}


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
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    res, lad = _points(scene, metric)
    nf = scene.get("reference", {}).get("noise_floor", {}).get(metric)
    positive = [e for _, _, e, _ in res if e > 0] + [e for _, _, e, _ in lad if e > 0]
    if nf and nf > 0:
        positive.append(nf)
    floor = min(positive) / 3.0 if positive else 1e-6
    times = [t[1] for _, t, _, _ in res] + [t for _, t, _, _ in lad]
    times += [t[2] for _, t, _, _ in res]
    times = [t for t in times if t > 0] or [1e-3]
    ys = [max(e, floor) for _, _, e, _ in res] + [max(e, floor) for _, _, e, _ in lad]
    ys += [nf] if nf and nf > 0 else []
    ys = ys or [1.0]

    dpi = 110
    figsize, rect, legend_cols = CHART_SIZES[size]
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
    ax.tick_params(labelsize=8)
    ax.grid(True, which="major", alpha=0.3)
    ax.grid(True, which="minor", alpha=0.08)

    kinds = {r.get("kind") for *_, r in res}
    colours = {"implementation": "tab:green", "model": "tab:blue"}
    clipped = []
    markers_xy = []
    for num, (med, tmin, tmax, _), e, r in res:
        kind = r.get("kind", "model")
        y = max(e, floor)
        zero = e <= 0
        if zero:
            clipped.append(num)
        c = colours.get(kind, "tab:blue")
        if tmax > tmin:
            ax.errorbar(
                [med],
                [y],
                xerr=[[med - tmin], [tmax - med]],
                fmt="none",
                ecolor=c,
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
            color=c,
            edgecolors="k" if r.get("pareto") else "none",
            linewidths=1.1,
            zorder=4,
        )
        markers_xy.append((med, y))
    if lad:
        lt = [t for _, t, _, _ in lad]
        le = [max(e, floor) for _, _, e, _ in lad]
        ax.plot(lt, le, "-s", ms=4, color="tab:orange", zorder=3)
        markers_xy += list(zip(lt, le))
    front = sorted(
        [(t[0], max(e, floor)) for _, t, e, r in res if r.get("pareto")]
        + [(t, max(e, floor)) for _, t, e, x in lad if x.get("pareto")]
    )
    if front:
        ax.step(
            [f[0] for f in front],
            [f[1] for f in front],
            where="post",
            color="k",
            lw=0.9,
            ls="--",
            zorder=1,
        )
    floor_drawn, note = None, None
    if nf and nf > 0:
        ax.axhline(nf, color="gray", lw=0.9, ls=":", zorder=1)
        floor_drawn = float(nf)
    else:
        note = ax.text(
            0.01,
            0.01,
            "reference noise floor = 0 (exact reference: delta lights only)",
            transform=ax.transAxes,
            fontsize=7,
            color="dimgray",
            va="bottom",
        )

    # legend: only what the chart shows
    from matplotlib.lines import Line2D

    handles = []
    if "model" in kinds or None in kinds:
        handles.append(
            Line2D([], [], ls="none", marker="o", color="tab:blue", label="local model (# = table)")
        )
    if "implementation" in kinds:
        handles.append(
            Line2D([], [], ls="none", marker="D", color="tab:green", label="implementation check")
        )
    if clipped:
        handles.append(
            Line2D([], [], ls="none", marker="v", color="gray", label="error 0 (axis floor)")
        )
    if any(t[2] > t[1] for _, t, _, _ in res):
        handles.append(Line2D([], [], color="gray", marker="|", label="timing min–max"))
    if lad:
        handles.append(
            Line2D([], [], color="tab:orange", marker="s", ms=4, label="Mitsuba direct (spp)")
        )
    if front:
        handles.append(Line2D([], [], color="k", ls="--", lw=0.9, label="Pareto front"))
    if floor_drawn is not None:
        handles.append(Line2D([], [], color="gray", ls=":", label="reference noise floor"))
    spread = any(t[2] > t[1] for _, t, _, _ in res)
    ax.set_xlabel(
        "time per frame [s], warm median" + ("; bars: min–max over runs" if spread else ""),
        fontsize=8.5,
    )
    ax.legend(
        handles=handles,
        fontsize=7.5,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.13 if size == "wide" else -0.19),
        ncol=legend_cols,
        frameon=False,
    )
    ax.set_ylabel(_METRIC_LABEL.get(metric, metric) + " (log)", fontsize=8.5)
    w, h = scene["resolution"]
    ax.set_title(f"{scene['scene']} — speed vs accuracy ({w}×{h})", fontsize=9.5)

    # labels: numbers for the local configurations, "N spp" for the ladder
    renderer = fig.canvas.get_renderer()  # text sizes need no full draw
    to_px = ax.transData.transform
    bbox = ax.get_window_extent(renderer)
    bounds = (bbox.x0 + 2, bbox.y0 + 2, bbox.x1 - 2, bbox.y1 - 2)
    texts, anchors = [], []
    for num, (med, *_), e, _r in res:
        texts.append((str(num), "black"))
        anchors.append(tuple(to_px((med, max(e, floor)))))
    for spp, t, e, _x in lad:
        texts.append((f"{spp} spp", "tab:orange"))
        anchors.append(tuple(to_px((t, max(e, floor)))))
    sizes = []
    for text, _ in texts:
        probe = ax.text(0, 0, text, fontsize=7, transform=None)
        ext = probe.get_window_extent(renderer)
        probe.remove()
        sizes.append((ext.width + 4, ext.height + 2))
    marker_boxes = [(x - 5, y - 5, x + 5, y + 5) for x, y in (to_px(p) for p in markers_xy)]
    obstacles = list(marker_boxes)
    if note is not None:
        e = note.get_window_extent(renderer)
        obstacles.append((e.x0, e.y0, e.x1, e.y1))
    if front:
        fx, fy = zip(*(to_px(p) for p in front))
        # the step path: horizontal to the next time, then vertical
        sx, sy = [fx[0]], [fy[0]]
        for i in range(1, len(fx)):
            sx += [fx[i], fx[i]]
            sy += [fy[i - 1], fy[i]]
        obstacles += _segment_boxes(sx, sy)
    if lad:
        lpx = [to_px((t, max(e, floor))) for _, t, e, _ in lad]
        obstacles += _segment_boxes([p[0] for p in lpx], [p[1] for p in lpx])
    for _, (_med, tmin, tmax, _), e, _r in res:  # the timing bars
        if tmax > tmin:
            (x0, y0), (x1, _) = to_px((tmin, max(e, floor))), to_px((tmax, max(e, floor)))
            obstacles += _segment_boxes([x0, x1], [y0, y0], step=5, half=2.5)
    if floor_drawn is not None:
        y = to_px((1.0, floor_drawn))[1]
        obstacles += _segment_boxes([bounds[0], bounds[2]], [y, y], step=6)
    boxes = place_labels(anchors, sizes, obstacles, bounds)
    inv = ax.transData.inverted().transform
    labels = {}
    for (text, colour), (ax_px, ay_px), b in zip(texts, anchors, boxes):
        cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
        ax.annotate(
            text,
            xy=inv((ax_px, ay_px)),
            xytext=inv((cx, cy)),
            fontsize=7,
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
    return {
        "figure": fig,
        "labels": labels,
        "markers": marker_boxes,
        "noise_floor": floor_drawn,
        "clipped": clipped,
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


# ----------------------------------------------------------------- tables


def _fmt(x) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        if x == 0:
            return "0"
        if not math.isfinite(x):
            return str(x)
        return f"{x:.3g}" if abs(x) >= 1e-3 else f"{x:.2e}"
    return str(x)


def _msec(seconds: float) -> str:
    ms = seconds * 1e3
    return f"{ms:.0f}" if ms >= 100 else f"{ms:.3g}"


def _ms(r: dict) -> str:
    med, tmin, tmax, _ = _timing(r)
    s = _msec(med)
    if tmax > tmin:
        s += f" ({_msec(tmin)}–{_msec(tmax)})"
    return s


def _percent(x: float, signed: bool = False) -> str:
    v = round(100 * x, 1) + 0.0  # + 0.0: no "-0.0"
    return f"{v:+.1f} %" if signed and v != 0 else f"{v:.1f} %"


#: (report.json key, column heading) of the results tables
COLUMNS = (
    ("delta_e2000_mean", "ΔE2000 mean"),
    ("delta_e2000_p95", "ΔE2000 p95"),
    ("flip_mean", "ꟻLIP mean"),
    ("rmse", "RMSE"),
    ("relmse", "relMSE"),
    ("smape", "SMAPE"),
    ("ztest_pass_fraction", "z-test pass"),
)
_KIND_TEXT = {"implementation": "implementation check", "model": "model"}


def _verdict(r: dict) -> str:
    if r.get("kind") != "implementation":
        return ""
    return "PASS" if r.get("passed") else "FAIL"


def _noise_text(s: dict) -> str:
    nf = s["reference"].get("noise_floor", {})
    parts = ", ".join(f"{k} {_fmt(v)}" for k, v in nf.items())
    if all(not v for v in nf.values()):
        return f"noise floor 0 ({parts}): the reference is exact (delta lights only)"
    return f"noise floor (two references, different seeds): {parts}"


# ----------------------------------------------------------------- images


def _scene_dir(s: dict, out_dir: Path) -> Path:
    ref = s.get("reference", {}).get("exr")
    if ref:
        return (out_dir / ref).parent
    return (out_dir / s["results"][0]["exr"]).parent


class _Images:
    """PNG files under ``<scene>/png/`` and their (downsampled) data URIs."""

    def __init__(self, s: dict, out_dir: Path):
        from ..outputs.png import encode_png, false_colour, preview_pixels

        self._encode, self._false, self._preview = encode_png, false_colour, preview_pixels
        self.out_dir = out_dir
        self.scene_dir = _scene_dir(s, out_dir)
        self.png_dir = self.scene_dir / "png"
        self.png_dir.mkdir(parents=True, exist_ok=True)

    def rel(self, path: Path) -> str:
        return os.path.relpath(path, self.out_dir)

    def _write(self, name: str, pixels: np.ndarray) -> tuple[str, str]:
        path = self.png_dir / name
        _atomic_bytes(path, self._encode(pixels))
        return self.rel(path), _uri(self._encode(_shrink(pixels)))

    def picture(self, name: str, rgb: np.ndarray) -> tuple[str, str]:
        return self._write(name, self._preview(np.clip(rgb, 0, None)))

    def error_map(self, name: str, values: np.ndarray, vmax: float) -> tuple[str, str]:
        return self._write(name, self._false(values, 0.0, vmax, MAP_CMAP))


def _gradient_css(cmap: str = MAP_CMAP, stops: int = 11) -> str:
    from matplotlib import colormaps

    cm = colormaps[cmap]
    cols = []
    for i in range(stops):
        r, g, b, _ = cm(i / (stops - 1))
        cols.append(
            f"#{int(r * 255):02x}{int(g * 255):02x}{int(b * 255):02x} {100 * i // (stops - 1)}%"
        )
    return "linear-gradient(to right," + ",".join(cols) + ")"


def _colour_bar_html(key: str) -> str:
    _, vmax, name, unit = MAP_SCALES[key]
    ticks = [0, vmax / 2, vmax]
    return (
        f"<div class=cbar role=img aria-label='colour bar {name} 0 to {_fmt(vmax)}'>"
        f"<div class=grad></div><div class=ticks>"
        + "".join(f"<span>{_fmt(float(t))}</span>" for t in ticks)
        + f"</div></div><small class=unit>{html.escape(name)}: {html.escape(unit)}</small>"
    )


def _write_colour_bars(out_dir: Path) -> dict[str, str]:
    from ..outputs.png import colour_bar_png

    paths = {}
    for key, (_, vmax, name, unit) in MAP_SCALES.items():
        p = out_dir / f"colour_bar_{key}.png"
        colour_bar_png(p, 0.0, vmax, f"{name} (colour bar 0–{_fmt(vmax)}; {unit.split(' (')[0]})")
        paths[key] = p.name
    return paths


# ----------------------------------------------------------------- per light


def _per_light_rows(s: dict) -> tuple[str, list[list[str]]] | None:
    pl = s.get("per_light")
    if not pl or not pl.get("lights"):
        return None
    rows = []
    for x in sorted(pl["lights"], key=lambda x: -x["error_share"]):
        rows.append(
            [
                x["emitter"],
                x["kind"],
                _percent(x["radiance_share"]),
                _percent(x["bias"], signed=True),
                _fmt(x["rmse"]),
                _percent(x["error_share"]),
            ]
        )
    note = (
        f"Configuration <code>{html.escape(pl['label'])}</code> (the most accurate), each light "
        "rendered alone by the local model and by Mitsuba <code>direct</code> (the reference's own "
        "per-emitter images). <i>share of radiance</i>: the light's part of the reference's "
        "luminance; <i>bias</i>: local ÷ reference luminance − 1 for that light; <i>share of "
        "error</i>: its part of Σ (local − reference)² over the lights."
    )
    if not pl.get("additive", True):
        note += (
            f" Note: the per-light images add up to the full render only within "
            f"{pl['sum_residual']:.1e} (relative)."
        )
    return note, rows


_PER_LIGHT_HEAD = (
    "light",
    "kind",
    "share of radiance",
    "bias",
    "RMSE",
    "share of error",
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
    out += ["", f"![speed–accuracy chart]({imgs['chart']})", ""]
    head = ["#", "configuration", "kind", "Pareto", "time [ms] (min–max)"]
    head += [h for _, h in COLUMNS] + ["check"]
    rows = []
    for i, x in enumerate(s["results"], 1):
        rows.append(
            [
                i,
                f"`{x['label']}`",
                _KIND_TEXT.get(x.get("kind"), x.get("kind")),
                "★" if x.get("pareto") else "",
                _ms(x),
            ]
            + [_fmt(x["metrics"].get(k)) for k, _ in COLUMNS]
            + [_verdict(x)]
        )
    out += ["### Configurations (numbers as on the chart)", ""] + _md_table(head, rows)
    out += ["", "### Mitsuba `direct` spp ladder (all emitters, one pass)", ""]
    out += _md_table(
        ["spp", "Pareto", "time [ms]", "ΔE2000 mean", "ꟻLIP mean", "RMSE"],
        [
            [
                x["spp"],
                "★" if x.get("pareto") else "",
                _msec(x["time_s"]),
                _fmt(x["metrics"]["delta_e2000_mean"]),
                _fmt(x["metrics"]["flip_mean"]),
                _fmt(x["metrics"]["rmse"]),
            ]
            for x in s.get("mitsuba_ladder", [])
        ],
    )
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
    import re

    return html.unescape(re.sub(r"<code>(.*?)</code>", r"`\1`", re.sub(r"</?i>", "*", text)))


# ----------------------------------------------------------------- html


def _zoom(uri: str, full: str, alt: str, caption: str) -> str:
    return (
        f"<a class=zoom href='{html.escape(full)}' data-caption='{html.escape(caption)}'>"
        f"<img src='{uri}' alt='{html.escape(alt)}' loading=lazy></a>"
    )


_NUMERIC = re.compile(r"^[\s★]*([-+]?[\d.]+(e[-+]?\d+)?\s*%?(\s*\(.*\))?|–|PASS|FAIL)?\s*$")


def _is_numeric_column(rows, j: int) -> bool:
    cells = [re.sub(r"<[^>]+>", "", str(r[j])) for r in rows]
    return any(c.strip() for c in cells) and all(_NUMERIC.match(c) for c in cells)


def _html_table(head, rows, cls="") -> str:
    """A table in a sideways-scrolling box; text columns left-, numbers right-aligned."""
    left = [not _is_numeric_column(rows, j) for j in range(len(head))]
    a = [" class=t" if x else "" for x in left]
    h = "".join(f"<th{a[j]}>{c}</th>" for j, c in enumerate(head))
    body = "".join(
        "<tr>" + "".join(f"<td{a[j]}>{c}</td>" for j, c in enumerate(r)) + "</tr>" for r in rows
    )
    return (
        f"<div class=scroll><table{cls}><thead><tr>{h}</tr></thead>"
        f"<tbody>{body}</tbody></table></div>"
    )


def _html_scene(s: dict, sid: str, chart_uri: str, imgs: dict, data_uris: dict) -> str:
    r = s["reference"]
    w, h = s["resolution"]
    parts = [f"<section id='{sid}'><h2>{html.escape(s['scene'])}</h2>"]
    facts = [
        f"{w}×{h} pixels",
        f"reference: Mitsuba <code>direct</code>, one emitter at a time, pixel-centre rays, "
        f"{r['spp']} spp ({r['time_s']:.2f} s)",
        html.escape(_noise_text(s)),
        f"seed {s.get('seed', '–')}",
        f"content hash <code>{html.escape(str(s.get('content_hash', '–'))[:16])}</code>",
    ]
    if s.get("path"):
        facts.append(f"file <code>{html.escape(s['path'])}</code>")
    parts.append("<p class=facts>" + " · ".join(facts) + "</p>")
    if s.get("failure_case"):
        parts.append(
            f"<p class=fc>Failure case: <b>{html.escape(s['failure_case'])}</b> — "
            f"expected: {html.escape(str(s.get('expectation')))}</p>"
        )
    if s.get("notes"):  # what the local model approximates or ignores in this scene
        parts.append("<p>Approximations: " + "; ".join(html.escape(n) for n in s["notes"]) + "</p>")
    if s.get("materials"):
        parts.append(
            "<p class=facts>Material mapping: "
            + "; ".join(
                f"<code>{html.escape(m['shape'])}</code>: {html.escape(str(m['mapping']))}"
                for m in s["materials"]
            )
            + "</p>"
        )
    layout_note = (
        "Numbers are the configurations of the table below; bars are the min–max "
        "time over the timing runs"
        if any(_timing(x)[2] > _timing(x)[1] for x in s["results"])
        else "Numbers are the configurations of the table below (no timing spread recorded)"
    )
    parts.append(
        "<figure class=chart>"
        + f"<a class=zoom href='{html.escape(imgs['chart'])}' data-caption='speed–accuracy "
        "chart'><picture><source media='(max-width: 700px)' "
        f"srcset='{data_uris['chart_narrow']}'><img src='{chart_uri}' "
        "alt='speed–accuracy chart'></picture></a>"
        + f"<figcaption>Speed vs accuracy (log–log). {layout_note}; orange: Mitsuba "
        "<code>direct</code> with all emitters at N spp; dashed: Pareto front; dotted: "
        "the reference's noise floor.</figcaption></figure>"
    )
    head = ["#", "configuration", "kind", "Pareto", "time [ms]<br><small>median (min–max)</small>"]
    head += [h_ for _, h_ in COLUMNS] + ["check"]
    rows = []
    for i, x in enumerate(s["results"], 1):
        v = _verdict(x)
        rows.append(
            [
                f"<b>{i}</b>",
                f"<code>{html.escape(x['label'])}</code>",
                _KIND_TEXT.get(x.get("kind"), html.escape(str(x.get("kind")))),
                "★" if x.get("pareto") else "",
                _ms(x),
            ]
            + [_fmt(x["metrics"].get(k)) for k, _ in COLUMNS]
            + [f"<span class={v.lower()}>{v}</span>" if v else ""]
        )
    parts.append("<h3>Configurations (numbers as on the chart)</h3>")
    parts.append(_html_table(head, rows, " class=results"))
    lad = s.get("mitsuba_ladder", [])
    if lad:
        parts.append("<h3>Mitsuba <code>direct</code> spp ladder (all emitters, one pass)</h3>")
        parts.append(
            _html_table(
                ["spp", "Pareto", "time [ms]", "ΔE2000 mean", "ꟻLIP mean", "RMSE"],
                [
                    [
                        x["spp"],
                        "★" if x.get("pareto") else "",
                        _msec(x["time_s"]),
                        _fmt(x["metrics"]["delta_e2000_mean"]),
                        _fmt(x["metrics"]["flip_mean"]),
                        _fmt(x["metrics"]["rmse"]),
                    ]
                    for x in lad
                ],
            )
        )
    pl = _per_light_rows(s)
    if pl:
        note, prow = pl
        for row, x in zip(prow, sorted(s["per_light"]["lights"], key=lambda x: -x["error_share"])):
            row[0] = f"<code>{html.escape(row[0])}</code>"
            row[5] = f"<span class=share style='--w:{100 * x['error_share']:.1f}%'>{row[5]}</span>"
        parts.append("<h3>Per-light breakdown</h3><p class=note>" + note + "</p>")
        parts.append(_html_table(_PER_LIGHT_HEAD, prow))
    # images: the reference once, then per configuration local | ΔE | ꟻLIP
    de_max, fl_max = MAP_SCALES["delta_e"][1], MAP_SCALES["flip"][1]
    parts.append(
        "<h3>Images</h3><p class=note>Click an image to enlarge it (pixels kept sharp; Esc "
        "closes). Error maps share one fixed scale across all configurations: "
        f"ΔE2000 0–{_fmt(de_max)}, ꟻLIP 0–{_fmt(fl_max)}; larger values show the top colour.</p>"
    )
    parts.append(
        "<div class=refrow><figure class=ref>"
        + _zoom(
            data_uris["reference"], imgs["reference"], "reference", "reference (Mitsuba direct)"
        )
        + f"<figcaption>Reference: Mitsuba <code>direct</code>, {r['spp']} spp · "
        f"<a href='{html.escape(imgs['reference_exr'])}'>EXR</a></figcaption></figure>"
        "<figure class=bars><figcaption>Colour bars of every map below</figcaption>"
        + _colour_bar_html("delta_e")
        + _colour_bar_html("flip")
        + "</figure></div>"
    )
    de_cap = f"ΔE2000 map, colour bar 0–{_fmt(de_max)} (ΔE units)"
    fl_cap = f"ꟻLIP map, colour bar 0–{_fmt(fl_max)} (unitless)"
    parts.append("<div class=grid>")
    for i, x in enumerate(s["results"], 1):
        row, uris = imgs["rows"][i - 1], data_uris["rows"][i - 1]
        m = x["metrics"]
        label = html.escape(x["label"])
        parts.append(
            f"<article class=card><h4><b>{i}</b> <code>{label}</code></h4>"
            f"<p class=meta>ΔE2000 mean {_fmt(m['delta_e2000_mean'])} "
            f"(max {_fmt(row['de_max'])}) · "
            f"ꟻLIP {_fmt(m['flip_mean'])} · {_ms(x)} ms · "
            f"<a href='{html.escape(x['exr'])}'>EXR</a></p><div class=trio>"
            f"<figure>{_zoom(uris['local'], row['local'], 'local', f'{i} {label}: local')}"
            "<figcaption>local</figcaption></figure>"
            "<figure>"
            + _zoom(uris["delta_e"], row["delta_e"], "ΔE2000 map", f"{i} {label}: {de_cap}")
            + f"<figcaption>ΔE2000 map, colour bar 0–{_fmt(de_max)} (ΔE units)</figcaption>"
            f"{_colour_bar_html('delta_e').split('<small')[0]}</figure>"
            "<figure>"
            + _zoom(uris["flip"], row["flip"], "ꟻLIP map", f"{i} {label}: {fl_cap}")
            + f"<figcaption>ꟻLIP map, colour bar 0–{_fmt(fl_max)} (unitless)</figcaption>"
            f"{_colour_bar_html('flip').split('<small')[0]}</figure>"
            "</div></article>"
        )
    parts.append("</div></section>")
    return "\n".join(parts)


_CSS = """*{box-sizing:border-box}
body{font:15px/1.5 system-ui,sans-serif;margin:0 auto;padding:12px 16px;max-width:1400px;color:#222}
h1{font-size:1.5em;margin:.3em 0}h2{font-size:1.3em;margin:.6em 0 .2em}
h3{font-size:1.05em;margin:1.2em 0 .3em}
h4{font-size:.95em;margin:0 0 .2em;overflow-wrap:anywhere}
nav{margin-bottom:8px}code{font-size:.92em;overflow-wrap:anywhere}
.facts,.note,.meta,figcaption{font-size:13px;color:#444}
.scroll{overflow-x:auto;max-width:100%;-webkit-overflow-scrolling:touch}
table{border-collapse:collapse;margin:6px 0 12px;font-size:12.5px}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:right;white-space:nowrap}
th{background:#f4f4f4}td.t,th.t,.prov td{text-align:left}
.pass{color:#1a7f37;font-weight:bold}.fail{color:#c00;font-weight:bold}
figure{margin:0}figure.chart img{width:100%;height:auto;border:1px solid #ddd}
.fc{background:#fff6e0;padding:4px 8px}section{border-top:2px solid #444;margin-top:24px}
img{image-rendering:pixelated;max-width:100%}a.zoom{cursor:zoom-in;display:block}
.refrow{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start}
.refrow figure.ref{flex:0 1 420px}
.refrow figure.ref img{width:100%;height:auto;border:1px solid #ddd}
.refrow figure.bars{flex:1 1 260px;max-width:420px}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(min(100%,520px),1fr));gap:14px}
.card{border:1px solid #ddd;border-radius:4px;padding:8px}
.trio{display:grid;grid-template-columns:repeat(3,1fr);gap:6px}
.trio img{width:100%;height:auto;border:1px solid #ddd}
.trio figcaption{font-size:11.5px;line-height:1.25}
.cbar{margin:4px 0}.cbar .grad{height:10px;border:1px solid #999;background:GRADIENT}
.cbar .ticks{display:flex;justify-content:space-between;font-size:11px;color:#333}
.unit{display:block;font-size:11.5px;color:#555;margin-bottom:6px}
.share{display:inline-block;min-width:5em;
background:linear-gradient(to right,#f4a582 var(--w),transparent var(--w))}
#zoom{position:fixed;inset:0;background:rgba(0,0,0,.94);display:flex;flex-direction:column;
align-items:center;justify-content:center;z-index:9;cursor:zoom-out;padding:10px}
#zoom[hidden]{display:none}
#zoom img{width:auto;height:auto;max-width:96vw;max-height:88vh;min-width:min(96vw,70vh)}
#zoom p{color:#eee;font-size:14px;margin:6px}.zbar{width:min(96vw,480px)}.zbar .ticks{color:#eee}
@media (max-width:600px){body{padding:8px}.trio{grid-template-columns:repeat(3,1fr)}}"""

_JS = """document.addEventListener('click',function(e){var a=e.target.closest('a.zoom');
var z=document.getElementById('zoom');if(a){e.preventDefault();z.querySelector('img').src=
a.querySelector('img').currentSrc||a.querySelector('img').src;z.querySelector('p').textContent=
a.dataset.caption||'';var b=a.parentElement.querySelector('.cbar');
z.querySelector('.zbar').innerHTML=b?b.outerHTML:'';z.hidden=false;}
else if(e.target.closest('#zoom')){z.hidden=true;}});document.addEventListener('keydown',
function(e){if(e.key==='Escape')document.getElementById('zoom').hidden=true;});"""


def _provenance_rows(report: dict) -> list[tuple[str, str]]:
    p = report.get("provenance") or {}
    rows = [
        ("command", p.get("command")),
        ("created", p.get("created")),
        ("host", p.get("host")),
        ("CPU", f"{p.get('cpu')} ({p.get('cpu_count')} threads)" if p.get("cpu") else None),
        (
            "versions",
            f"localillum {report.get('localillum_version')}, Mitsuba "
            f"{report.get('mitsuba_version')}, Dr.Jit {p.get('drjit_version', '?')}",
        ),
        ("variant", report.get("variant") or p.get("variant")),
    ]
    return [(k, str(v)) for k, v in rows if v]


def write_reports(report: dict, out_dir: Path) -> dict[str, Path]:
    """Write report.json, report.md and report.html (and their PNGs) into ``out_dir``.

    The EXRs the results name (``exr`` keys, relative to ``out_dir``) and
    each scene's ``reference.exr`` beside them must exist.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"report.{k}" for k in ("json", "md", "html")}
    _atomic_text(paths["json"], json.dumps(report, indent=2, allow_nan=False, default=_json))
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
    _atomic_text(paths["md"], "\n".join(md))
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
        + "</nav><div class=scroll><table class=prov>"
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
    _atomic_text(paths["html"], page)
    return paths


def _scene_images(s: dict, out_dir: Path) -> tuple[dict, dict]:
    """Write a scene's PNGs; (relative file paths, data URIs) of each."""
    im = _Images(s, out_dir)
    chart = speed_accuracy_chart(s)
    chart_path = im.png_dir / "chart.png"
    _atomic_bytes(chart_path, chart)
    narrow = speed_accuracy_chart(s, size="narrow")
    ref_exr = im.scene_dir / "reference.exr"
    ref_layers, _ = read_exr(ref_exr)
    files: dict[str, Any] = {"chart": im.rel(chart_path), "reference_exr": im.rel(ref_exr)}
    uris: dict[str, Any] = {"chart": _uri(chart), "chart_narrow": _uri(narrow)}
    files["reference"], uris["reference"] = im.picture("reference.png", ref_layers["beauty"])
    files["rows"], uris["rows"] = [], []
    de_max, fl_max = MAP_SCALES["delta_e"][1], MAP_SCALES["flip"][1]
    for x in s["results"]:
        layers, _ = read_exr(out_dir / x["exr"])
        stem = _safe(Path(x["exr"]).stem)
        row, urow = {}, {}
        row["local"], urow["local"] = im.picture(f"{stem}.png", layers["beauty"])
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
