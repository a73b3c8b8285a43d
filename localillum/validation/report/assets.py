"""Shared by the report writers: the metric scales and colour map, atomic
files, number formatting, the PNG images and colour bars, the per-light rows."""

from __future__ import annotations

import base64
import html
import math
import os
from pathlib import Path

import numpy as np

from ...outputs.files import atomic_write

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


# ----------------------------------------------------------------- files


def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


def _shrink(a: np.ndarray, max_side: int = MAX_EMBEDDED_SIDE) -> np.ndarray:
    """Nearest-neighbour downsample to at most ``max_side`` (no blur of errors)."""
    h, w = a.shape[:2]
    step = math.ceil(max(h, w) / max_side)
    return a[::step, ::step] if step > 1 else a


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-._" else "_" for c in label)


def _timing(r: dict) -> tuple[float, float, float, int | None]:
    """(median, min, max) seconds and the number of runs of a result."""
    t = r.get("timing") or {}
    med = float(t.get("median_s", r["time_s"]))
    return med, float(t.get("min_s", med)), float(t.get("max_s", med)), t.get("runs")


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


def _ties(s: dict, x: dict) -> str:
    """The numbers (as on the chart) of the configurations whose median's 95 %
    confidence interval overlaps ``x``'s: not resolved as faster or slower."""
    num = {r["label"]: i for i, r in enumerate(s["results"], 1)}
    return ", ".join(f"#{num[lb]}" for lb in x.get("time_overlaps", []) if lb in num)


#: the heading of the column :func:`_ties` fills
TIES_HEAD = "as fast as (95 % CIs overlap)"


def _timing_text(s: dict) -> str:
    """How the scene's times were measured, in one sentence (from ``timing_method``)."""
    tm = s.get("timing_method") or {}
    res = tm.get("resolution")
    if not res:
        return ""
    runs = [
        x["timing"]["runs"] for x in s["results"] + s.get("mitsuba_ladder", []) if x.get("timing")
    ]
    span = (
        f"{min(runs)}–{max(runs)}"
        if runs and min(runs) != max(runs)
        else str(runs[0] if runs else "?")
    )
    text = (
        f"Times at {res[0]}×{res[1]} ("
        + ("--resolution" if tm.get("frame") == "--resolution" else "the film's resolution")
        + (
            f"; errors at {tm['error_resolution'][0]}×{tm['error_resolution'][1]}"
            if tm.get("error_resolution") and tm["error_resolution"] != res
            else ""
        )
        + f"): median of {span} warm runs interleaved round-robin, in brackets min–max"
    )
    rv = tm.get("resolve")
    if rv:
        text += (
            f"; runs repeated until each median's 95 % confidence interval is within "
            f"{100 * rv['rel_ci']:g} % of it (at most {rv['max_runs']} runs, {rv['budget_s']:g} s)"
        )
        if tm.get("all_resolved") is False:
            text += " — not every median was resolved within that"
    return text + "."


def _percent(x: float, signed: bool = False) -> str:
    v = round(100 * x, 1) + 0.0  # + 0.0: no "-0.0"
    return f"{v:+.1f} %" if signed and v != 0 else f"{v:.1f} %"


#: (report.json key, column heading) of the results tables
COLUMNS = (
    ("delta_e2000_mean", "ΔE2000 mean"),
    ("mean_ratio", "mean ratio (bias)"),
    ("delta_e2000_p95", "ΔE2000 p95"),
    ("flip_mean", "ꟻLIP mean"),
    ("rmse", "RMSE"),
    ("relmse", "relMSE"),
    ("smape", "SMAPE"),
    ("ztest_pass_fraction", "z-test pass"),
)
#: the columns of the Mitsuba spp ladder's table (report.md and report.html)
LADDER_HEAD = (
    "spp",
    "Pareto",
    "time [ms]",
    "ΔE2000 mean",
    "mean ratio (bias)",
    "ꟻLIP mean",
    "RMSE",
)


def _ladder_rows(s: dict) -> list[list]:
    """The rows of a scene's Mitsuba spp ladder, as :data:`LADDER_HEAD`."""
    return [
        [
            x["spp"],
            "★" if x.get("pareto") else "",
            _ms(x),
            _fmt(x["metrics"]["delta_e2000_mean"]),
            _fmt(x["metrics"].get("mean_ratio")),
            _fmt(x["metrics"]["flip_mean"]),
            _fmt(x["metrics"]["rmse"]),
        ]
        for x in s.get("mitsuba_ladder", [])
    ]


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
        from ...outputs.png import encode_png, false_colour, preview_pixels

        self._encode, self._false, self._preview = encode_png, false_colour, preview_pixels
        self.out_dir = out_dir
        self.scene_dir = _scene_dir(s, out_dir)
        self.png_dir = self.scene_dir / "png"
        self.png_dir.mkdir(parents=True, exist_ok=True)

    def rel(self, path: Path) -> str:
        return os.path.relpath(path, self.out_dir)

    def _write(self, name: str, pixels: np.ndarray) -> tuple[str, str]:
        path = self.png_dir / name
        atomic_write(path, self._encode(pixels))
        return self.rel(path), _uri(self._encode(_shrink(pixels)))

    def picture(self, name: str, rgb: np.ndarray) -> tuple[str, str]:
        return self._write(name, self._preview(np.clip(rgb, 0, None)))

    def rgbe(self, rgb: np.ndarray) -> str:
        """A data URI of the (downsampled) radiance as an RGBE PNG (:func:`rgbe_pixels`)."""
        return _uri(self._encode(rgbe_pixels(_shrink(np.asarray(rgb)))))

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
    from ...outputs.png import colour_bar_png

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
        "per-emitter images), emission excluded from both (what the camera sees of a lamp or "
        "the background is no light's error): the per-light images plus the emission layer "
        "sum to the local image. <i>share of radiance</i>: the light's part of the reference's "
        "luminance; <i>bias</i>: local ÷ reference luminance − 1 for that light; <i>share of "
        "error</i>: its part of Σ (local − reference)² over the lights."
    )
    if not pl.get("additive", True):
        note += (
            f" Note: the per-light images plus emission add up to the full render only within "
            f"{pl['sum_residual']:.1e} (relative)."
        )
    worst = max(abs(x["bias"]) for x in pl["lights"])
    if worst <= EXACT_BIAS:
        note += (
            f" Every light is exact here (|bias| ≤ {worst:.1e}): the error of this "
            "configuration is float rounding, no light's model error."
        )
    return note, rows


#: a per-light bias this small is float rounding (float32 sums of the lights'
#: terms), not a model error: the breakdown says so instead of "0.0 %" rows
EXACT_BIAS = 1e-4


_PER_LIGHT_HEAD = (
    "light",
    "kind",
    "share of radiance",
    "bias",
    "RMSE",
    "share of error",
)


# ----------------------------------------------------------------- merged rows


def merged_results(results: list[dict]) -> list[list[dict]]:
    """The results grouped by identical metrics (every value equal), in
    order of first appearance: configurations that render the same image
    (e.g. ``shadows`` and ``no-shadows`` where SH9 lighting has no visibility)
    are one row listing them all. Within a group the fastest comes first."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        key = (r.get("kind"), tuple(sorted((k, v) for k, v in r["metrics"].items())))
        groups.setdefault(key, []).append(r)
    return [sorted(g, key=lambda r: float(r["time_s"])) for g in groups.values()]


# ----------------------------------------------------------------- method notes

#: how ΔE2000 is computed, stated on every page (the white point)
WHITE_POINT_TEXT = (
    "ΔE2000: CIEDE2000 in CIELAB with the D65 white of linear Rec. 709/sRGB; both images "
    "are divided by the reference's 99th-percentile luminance, so that luminance is "
    "L* = 100 (brighter highlights exceed 100)"
)


def timing_text(s: dict) -> str:
    """The scene's timing method in one sentence (report.json ``timing_method``)."""
    tm = s.get("timing_method") or {}
    runs = tm.get("runs")
    text = _timing_text(s) or (
        f"Timing: {runs} {tm.get('description') or 'median of warm runs'}"
        if runs
        else f"Timing: {tm.get('description') or 'median of warm runs'}"
    )
    return text + "; cold times (tracing, JIT compile) are in report.json (cold_s, compile_s)"


# ----------------------------------------------------------------- RGBE images for the viewer


def rgbe_pixels(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB (H, W, 3) → (2H, W, 3) uint8: the Radiance RGBE mantissas on
    top, the shared exponent (in every channel) below, so an opaque 8-bit PNG
    carries HDR radiance to the page's viewer (exposure, pixel readout) with
    about 0.4 % precision (Ward 1991, "Real Pixels", Graphics Gems II).

    Decoding: ``c = (mantissa + 0.5) · 2^(exponent − 136)``, 0 where the
    exponent is 0 (values below 1e-30 and negative values are stored as 0).
    """
    a = np.clip(np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0, posinf=0.0), 0.0, 1e30)
    m = a.max(axis=-1)
    frac, exp = np.frexp(m)  # m = frac · 2^exp, frac in [0.5, 1)
    lit = m > 1e-30
    exp = np.clip(exp, -127, 127)
    scale = np.where(lit, 256.0 / np.exp2(exp.astype(np.float64)), 0.0)
    mant = np.clip(np.floor(a * scale[..., None]), 0, 255).astype(np.uint8)
    e = np.where(lit, exp + 128, 0).astype(np.uint8)
    return np.concatenate([mant, np.repeat(e[..., None], 3, axis=-1)], axis=0)


def rgbe_decode(pixels: np.ndarray) -> np.ndarray:
    """The inverse of :func:`rgbe_pixels` (what the page's JavaScript does)."""
    h = pixels.shape[0] // 2
    mant, e = pixels[:h].astype(np.float64), pixels[h:, :, 0].astype(np.float64)
    return np.where(e[..., None] > 0, (mant + 0.5) * np.exp2(e - 136.0)[..., None], 0.0)
