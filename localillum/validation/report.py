"""Reports of ``validate``: report.json (design.md §7), report.md and a
self-contained report.html (images as data URIs) with the speed–accuracy
chart (matplotlib, log–log, Pareto front marked)."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs.exr import atomic_write, read_exr
from ..outputs.png import srgb_oetf

__all__ = ["write_reports", "speed_accuracy_chart", "REPORT_METRIC"]

#: the error on the chart's y axis
REPORT_METRIC = "delta_e2000_mean"
_FLOOR = 1e-6


def _atomic_text(path: Path, text: str) -> None:
    atomic_write(path, text)


def _png_uri(rgb: np.ndarray) -> str:
    from PIL import Image

    img = (np.clip(srgb_oetf(np.clip(rgb, 0, None)), 0, 1) * 255 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _map_uri(values: np.ndarray, vmax: float) -> str:
    import matplotlib

    cmap = matplotlib.colormaps["magma"]
    v = np.nan_to_num(values / max(vmax, 1e-12), nan=0.0)
    rgba = cmap(np.clip(v, 0, 1))
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray((rgba[..., :3] * 255).astype(np.uint8)).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def speed_accuracy_chart(scene: dict[str, Any], metric: str = REPORT_METRIC) -> bytes:
    """PNG bytes: time (log) vs error (log); local configs, Mitsuba ladder, Pareto front."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8), dpi=110)
    res = scene["results"]
    pts = []
    for r in res:
        t, e = r["time_s"], max(r["metrics"][metric], _FLOOR)
        marker = "D" if r.get("kind") == "implementation" else "o"
        ax.scatter(
            [t],
            [e],
            marker=marker,
            s=36,
            zorder=3,
            edgecolors="k" if r.get("pareto") else "none",
            linewidths=1.2,
            color="tab:blue" if r.get("kind") != "implementation" else "tab:green",
        )
        pts.append((t, e, r["label"], r.get("pareto", False)))
    lad = scene.get("mitsuba_ladder", [])
    if lad:
        ax.plot(
            [x["time_s"] for x in lad],
            [max(x["metrics"][metric], _FLOOR) for x in lad],
            "-s",
            color="tab:orange",
            label="Mitsuba direct, spp ladder",
            zorder=2,
        )
        for x in lad:
            ax.annotate(
                f"{x['spp']}",
                (x["time_s"], max(x["metrics"][metric], _FLOOR)),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=7,
                color="tab:orange",
            )
    front = sorted(
        [(t, e) for t, e, _, p in pts if p]
        + [(x["time_s"], max(x["metrics"][metric], _FLOOR)) for x in lad if x.get("pareto")]
    )
    if front:
        ax.step(
            [f[0] for f in front],
            [f[1] for f in front],
            where="post",
            color="k",
            lw=1,
            ls="--",
            label="Pareto front",
            zorder=1,
        )
    for t, e, label, p in pts:
        if p:
            ax.annotate(
                label.replace("scene/", "").replace("/1spp", ""),
                (t, e),
                textcoords="offset points",
                xytext=(5, -9),
                fontsize=6.5,
            )
    nf = scene["reference"]["noise_floor"].get(metric)
    if nf:
        ax.axhline(max(nf, _FLOOR), color="gray", lw=0.8, ls=":", label="reference noise floor")
    ax.scatter([], [], marker="o", color="tab:blue", label="local model configuration")
    ax.scatter([], [], marker="D", color="tab:green", label="implementation check")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("time per frame [s] (warm median)")
    ax.set_ylabel({"delta_e2000_mean": "mean ΔE2000", "flip_mean": "mean ꟻLIP"}.get(metric, metric))
    ax.set_title(
        f"{scene['scene']} — speed vs accuracy ({scene['resolution'][0]}×{scene['resolution'][1]})",
        fontsize=10,
    )
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def _fmt(x) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        if x == 0:
            return "0"
        return f"{x:.3g}" if abs(x) >= 1e-3 else f"{x:.2e}"
    return str(x)


COLUMNS = (
    "time_s",
    "delta_e2000_mean",
    "delta_e2000_p95",
    "flip_mean",
    "rmse",
    "relmse",
    "smape",
    "ztest_pass_fraction",
)


def _md_scene(s: dict) -> str:
    out = [f"## {s['scene']}", ""]
    r = s["reference"]
    out.append(
        f"{s['resolution'][0]}×{s['resolution'][1]}; reference: Mitsuba `direct`, "
        f"one emitter at a time, pixel-centre rays, {r['spp']} spp, "
        f"{r['time_s']:.2f} s; noise floor: "
        + ", ".join(f"{k} {_fmt(v)}" for k, v in r["noise_floor"].items())
    )
    if s.get("failure_case"):
        out.append(f"\nFailure case: **{s['failure_case']}** — expected: {s.get('expectation')}")
    out.append(
        "\nMaterial mapping: "
        + "; ".join(f"`{m['shape']}`: {m['mapping']}" for m in s.get("materials", []))
    )
    if s.get("notes"):  # what the local model approximates or ignores in this scene
        out.append("\nApproximations: " + "; ".join(s["notes"]))
    for kind, title in (
        ("implementation", "Implementation checks (same BRDF, must match)"),
        ("model", "Model error (local model vs physically based reference)"),
    ):
        rows = [x for x in s["results"] if x.get("kind") == kind]
        if not rows:
            continue
        out += [
            "",
            f"### {title}",
            "",
            "| config | pareto | "
            + " | ".join(COLUMNS)
            + (" | passed |" if kind == "implementation" else " |"),
            "|---|---|" + "---|" * len(COLUMNS) + ("---|" if kind == "implementation" else ""),
        ]
        for x in rows:
            vals = [x["time_s"]] + [x["metrics"][c] for c in COLUMNS[1:]]
            line = (
                f"| `{x['label']}` | {'★' if x.get('pareto') else ''} | "
                + " | ".join(_fmt(v) for v in vals)
                + " |"
            )
            if kind == "implementation":
                line += f" {'PASS' if x.get('passed') else 'FAIL'} |"
            out.append(line)
    out += [
        "",
        "### Mitsuba `direct` spp ladder (all emitters, one pass)",
        "",
        "| spp | pareto | time_s | delta_e2000_mean | flip_mean | rmse |",
        "|---|---|---|---|---|---|",
    ]
    for x in s["mitsuba_ladder"]:
        m = x["metrics"]
        out.append(
            f"| {x['spp']} | {'★' if x.get('pareto') else ''} | {_fmt(x['time_s'])} | "
            f"{_fmt(m['delta_e2000_mean'])} | {_fmt(m['flip_mean'])} | {_fmt(m['rmse'])} |"
        )
    return "\n".join(out)


def _html_scene(s: dict, out_dir: Path) -> str:
    parts = [f"<section><h2>{html.escape(s['scene'])}</h2>"]
    r = s["reference"]
    parts.append(
        f"<p>{s['resolution'][0]}×{s['resolution'][1]} · reference: Mitsuba "
        f"<code>direct</code>, one emitter at a time, pixel-centre rays, {r['spp']} spp "
        f"({r['time_s']:.2f} s) · noise floor: "
        + ", ".join(f"{k} {_fmt(v)}" for k, v in r["noise_floor"].items())
        + "</p>"
    )
    if s.get("failure_case"):
        parts.append(
            f"<p class=fc>Failure case: <b>{html.escape(s['failure_case'])}</b> — "
            f"expected: {html.escape(str(s.get('expectation')))}</p>"
        )
    if s.get("notes"):
        parts.append("<p>Approximations: " + "; ".join(html.escape(n) for n in s["notes"]) + "</p>")
    chart = base64.b64encode(speed_accuracy_chart(s)).decode()
    parts.append(
        f"<img class=chart alt='speed–accuracy chart' src='data:image/png;base64,{chart}'>"
    )
    ref_layers, _ = read_exr(out_dir / s["results"][0]["exr"].rsplit("/", 1)[0] / "reference.exr")
    ref = ref_layers["beauty"]
    for kind, title in (("implementation", "Implementation checks"), ("model", "Model error")):
        rows = [x for x in s["results"] if x.get("kind") == kind]
        if not rows:
            continue
        parts.append(
            f"<h3>{title}</h3><table><tr><th>config</th><th>Pareto</th>"
            + "".join(f"<th>{c}</th>" for c in COLUMNS)
            + ("<th>z-test</th>" if kind == "implementation" else "")
            + "</tr>"
        )
        for x in rows:
            vals = [x["time_s"]] + [x["metrics"][c] for c in COLUMNS[1:]]
            cls = " class=pareto" if x.get("pareto") else ""
            row = (
                f"<tr{cls}><td><code>{html.escape(x['label'])}</code></td><td>"
                f"{'★' if x.get('pareto') else ''}</td>"
                + "".join(f"<td>{_fmt(v)}</td>" for v in vals)
            )
            if kind == "implementation":
                ok = x.get("passed")
                row += f"<td class={'pass' if ok else 'fail'}>{'PASS' if ok else 'FAIL'}</td>"
            parts.append(row + "</tr>")
        parts.append("</table>")
    parts.append("<h3>Images: reference | local | ΔE2000 | ꟻLIP</h3><div class=strips>")
    dmax = max(
        max(np.nanmax(read_exr(out_dir / x["exr"])[0]["delta_e"]) for x in s["results"]), 1e-6
    )
    for x in s["results"]:
        layers, _ = read_exr(out_dir / x["exr"])
        parts.append(
            f"<figure><figcaption><code>{html.escape(x['label'])}</code> · ΔE "
            f"{_fmt(x['metrics']['delta_e2000_mean'])} · ꟻLIP {_fmt(x['metrics']['flip_mean'])}"
            f" · {x['time_s'] * 1e3:.1f} ms</figcaption>"
            f"<img src='{_png_uri(ref)}' alt=reference><img src='{_png_uri(layers['beauty'])}' "
            f"alt=local><img src='{_map_uri(layers['delta_e'], dmax)}' alt='ΔE map'>"
            f"<img src='{_map_uri(layers['flip'], 1.0)}' alt='FLIP map'></figure>"
        )
    parts.append("</div></section>")
    return "\n".join(parts)


_CSS = """body{font:14px/1.45 system-ui,sans-serif;margin:24px;max-width:1400px;color:#222}
table{border-collapse:collapse;margin:8px 0 16px}td,th{border:1px solid #ccc;padding:3px 7px;
font-size:12px;text-align:right}td:first-child{text-align:left}tr.pareto{background:#f3f8e8}
.pass{color:#1a7f37;font-weight:bold}.fail{color:#c00;font-weight:bold}img.chart{max-width:760px;
border:1px solid #ddd}.strips figure{margin:6px 0}.strips img{image-rendering:pixelated;
width:220px;margin-right:4px;border:1px solid #ddd}figcaption{font-size:12px}
.fc{background:#fff6e0;padding:4px 8px}section{border-top:2px solid #444;margin-top:24px}"""


def write_reports(report: dict, out_dir: Path) -> dict[str, Path]:
    """Write report.json, report.md and report.html into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"report.{k}" for k in ("json", "md", "html")}
    _atomic_text(paths["json"], json.dumps(report, indent=2, allow_nan=False, default=_json))
    md = [
        "# localillum validation report",
        "",
        f"localillum {report['localillum_version']} · Mitsuba {report['mitsuba_version']} · "
        f"variant {report.get('variant', '')}",
        "",
    ]
    md += [_md_scene(s) + "\n" for s in report["scenes"]]
    _atomic_text(paths["md"], "\n".join(md))
    body = "\n".join(_html_scene(s, out_dir) for s in report["scenes"])
    page = (
        f"<!doctype html><html><head><meta charset=utf-8><title>localillum validation"
        f"</title><style>{_CSS}</style></head><body><h1>localillum validation report</h1>"
        f"<p>localillum {report['localillum_version']} · Mitsuba "
        f"{report['mitsuba_version']} · variant {html.escape(report.get('variant', ''))}. "
        "Implementation checks must match Mitsuba (z-test ≥ 99.75 %, exact for delta "
        "lights); model rows measure how far the local model is from Mitsuba's "
        "physically based direct lighting. ★ = on the Pareto front of time vs mean "
        f"ΔE2000.</p>{body}</body></html>"
    )
    _atomic_text(paths["html"], page)
    return paths


def _json(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    raise TypeError(type(x))
