"""Does some local configuration beat Mitsuba's ``direct`` at 16 spp? Per scene.

For each scene, ``localillum validate --quick`` (its own process, the
reference cache shared) renders the pruned grid of local configurations and
Mitsuba's spp ladder, times both at the film's resolution (warm, interleaved
rounds, medians; the report's ``timing_method``) and computes the errors
against the reference. From its report.json this prints one row per scene:

- the most accurate local configuration: its label, median time, mean ΔE2000
  and mean ratio (bias);
- the cheapest local configuration at least as accurate as Mitsuba at 16 spp
  (mean ΔE2000 ≤ the 16-spp rung's), its time;
- Mitsuba ``direct`` at 16 spp: time and mean ΔE2000;
- the noise floor (ΔE2000 between two references of different seeds);
- **dominates**: ``yes`` when some local configuration is at least as
  accurate as the 16-spp rung *and* no slower (its median time ≤ the rung's),
  with the speed-up (rung time ÷ local time); else ``no`` and why (the best
  ΔE where none is as accurate, or the speed ratio of the cheapest that is).

Usage::

    python tools/target_table.py SCENE.xml ... -o DIR [--side N] [--json OUT] [-- VALIDATE ARGS]

``--side N`` times and validates each scene at its film scaled (aspect kept)
to N pixels on the long side (``validate --resolution``), as a user who
renders it smaller would; without it, at the film's size.

Scenes are Mitsuba XML files or ``builtin:NAME``; the validate outputs go to
``DIR/<scene name>/``. Scenes that validate refuses (exit 2) are listed with
their reason. Timings are as good as the machine is quiet: the ratios come
from one interleaved run per scene, so they hold under load better than the
absolute times do.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

#: the spp of Mitsuba's ladder rung the target compares against (issue 20)
TARGET_SPP = 16


def scene_row(report: dict) -> dict:
    """The table's row of the first scene of a validate report.json."""
    sc = report["scenes"][0]
    de = "delta_e2000_mean"
    results = [r for r in sc["results"] if r["finite"] and r["metrics"][de] is not None]
    rung = next((r for r in sc["mitsuba_ladder"] if r["spp"] == TARGET_SPP), None)
    best = min(results, key=lambda r: (r["metrics"][de], r["time_s"]))
    row = {
        "scene": Path(sc["scene"]).name,
        "resolution": (sc.get("timing_method") or {}).get("resolution", sc["resolution"]),
        "error_resolution": sc["resolution"],
        "best": best["label"],
        "best_time_s": best["time_s"],
        "best_delta_e": best["metrics"][de],
        "best_mean_ratio": best["metrics"]["mean_ratio"],
        "noise_floor": sc["reference"]["noise_floor"]["delta_e2000_mean"],
        "reference_spp": sc["reference"]["spp"],
        "mitsuba_time_s": rung["time_s"] if rung else None,
        "mitsuba_delta_e": rung["metrics"][de] if rung else None,
        "as_accurate": None,
        "as_accurate_time_s": None,
        "dominates": None,
        "speedup": None,
    }
    if rung is None:
        return row
    ok = [r for r in results if r["metrics"][de] <= rung["metrics"][de]]
    if ok:
        cheap = min(ok, key=lambda r: r["time_s"])
        row["as_accurate"] = cheap["label"]
        row["as_accurate_time_s"] = cheap["time_s"]
        row["speedup"] = rung["time_s"] / cheap["time_s"]
        row["dominates"] = cheap["time_s"] <= rung["time_s"]
    else:
        row["dominates"] = False
    return row


def _ms(t) -> str:
    return "–" if t is None else f"{t * 1e3:.1f} ms"


def _num(x, fmt=".2f") -> str:
    return "–" if x is None else format(x, fmt)


def markdown(rows: list[dict]) -> str:
    """The README's table."""
    out = [
        "| scene | timed at (errors at) | most accurate local config | time | ΔE | mean ratio "
        f"| Mitsuba {TARGET_SPP} spp | ΔE | noise floor | dominates |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "refused" in r:
            out.append(f"| `{r['scene']}` | | refused: {r['refused']} | | | | | | | |")
            continue
        if r["dominates"]:
            verdict = f"**yes**: `{r['as_accurate']}` {r['speedup']:.2f}× faster"
        elif r["as_accurate"]:
            verdict = f"no: `{r['as_accurate']}` as accurate, {1 / r['speedup']:.2f}× slower"
        elif r["mitsuba_delta_e"] is None:
            verdict = "no 16-spp rung"
        else:
            verdict = f"no: best ΔE {r['best_delta_e']:.2f} > {r['mitsuba_delta_e']:.2f}"
        w, h = r["resolution"]
        ew, eh = r.get("error_resolution", r["resolution"])
        out.append(
            f"| `{r['scene']}` | {w}×{h} ({ew}×{eh}) | `{r['best']}` | {_ms(r['best_time_s'])} "
            f"| {_num(r['best_delta_e'])} | {_num(r['best_mean_ratio'], '.3f')} "
            f"| {_ms(r['mitsuba_time_s'])} | {_num(r['mitsuba_delta_e'])} "
            f"| {_num(r['noise_floor'])} | {verdict} |"
        )
    n = [r for r in rows if "refused" not in r]
    out.append("")
    out.append(f"{sum(bool(r['dominates']) for r in n)} of {len(n)} scenes dominated.")
    return "\n".join(out)


def scaled_resolution(scene: str, side: int) -> str | None:
    """``"WxH"``: the scene's film scaled to ``side`` on its long side, as
    validate's ``--max-side`` scales it (:func:`localillum.validation.sweep.downscale`)."""
    import localillum as li
    from localillum.validation.sweep import downscale

    try:
        w, h = downscale(li.load(scene).resolution, side)
    except li.BadInputError:
        return None  # validate names the problem
    return f"{w}x{h}"


def run_scene(scene: str, out: Path, extra: list[str], side: int | None = None) -> dict:
    """Validate one scene in its own process; its row (or its refusal)."""
    name = Path(scene).stem if not scene.startswith("builtin:") else scene.split(":", 1)[1]
    folder = out / name
    res = scaled_resolution(scene, side) if side else None
    extra = extra + (["--resolution", res] if res else [])
    cmd = [sys.executable, "-m", "localillum", "-q", "validate", scene, "--quick"]
    cmd += ["-o", str(folder)]
    proc = subprocess.run(cmd + extra, capture_output=True, text=True, env=os.environ.copy())
    report = folder / "report.json"
    if proc.returncode not in (0, 1) or not report.is_file():
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        why = lines[-1] if lines else f"exit {proc.returncode}"
        return {"scene": Path(scene).name, "refused": why}
    return scene_row(json.loads(report.read_text()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("-o", "--output", required=True, type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--side", type=int, help="time at the film scaled to this long side")
    args, extra = ap.parse_known_args(argv)
    extra = [a for a in extra if a != "--"]
    rows = []
    for scene in args.scenes:
        rows.append(run_scene(scene, args.output, extra, args.side))
        r = rows[-1]
        print(f"{r['scene']}: {r.get('dominates', r.get('refused'))}", file=sys.stderr)
        if args.json:  # after every scene: a walk of hours keeps what it measured
            args.json.write_text(json.dumps(rows, indent=2))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
