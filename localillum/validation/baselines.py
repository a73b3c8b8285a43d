"""Accuracy regression baselines: record a report's metrics, fail when one grows.

``validation/baselines.json`` stores, per scene and configuration label,
each metric's value and tolerance. The tolerance is derived from the
reference's noise floor (the same metric between two references of
different seeds), not guessed:

.. math:: \\tau_m = k\\,\\mathrm{floor}_m + r\\,|v_m| + a_m

with ``k = 3`` (three noise floors), ``r = 10⁻³`` (float32 / LLVM drift across
machines) and a tiny absolute ``a_m`` for metrics whose floor is exactly 0
(delta-light scenes, where the reference is deterministic).
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import BadInputError

__all__ = ["make_baselines", "check_baselines", "load_baselines", "tolerance"]

NOISE_FLOORS = 3.0
REL_DRIFT = 1e-3
ABS_DRIFT = {
    "rmse": 1e-6,
    "relmse": 1e-6,
    "smape": 1e-5,
    "delta_e2000_mean": 1e-3,
    "delta_e2000_p95": 1e-3,
    "flip_mean": 1e-4,
    "ztest_pass_fraction": 1e-3,
}
HIGHER_IS_BETTER = {"ztest_pass_fraction"}


def tolerance(metric: str, value: float, floor: float) -> float:
    return NOISE_FLOORS * abs(floor) + REL_DRIFT * abs(value) + ABS_DRIFT.get(metric, 1e-6)


def make_baselines(report: dict) -> dict:
    """Baselines from a validate report (every scene, every configuration)."""
    scenes = {}
    for s in report["scenes"]:
        floors = s["reference"].get("noise_floor_all", s["reference"]["noise_floor"])
        configs = {}
        for r in s["results"]:
            configs[r["label"]] = {
                m: {"value": v, "tolerance": tolerance(m, v, floors.get(m, 0.0))}
                for m, v in r["metrics"].items()
            }
        scenes[s["scene"]] = {
            "resolution": s["resolution"],
            "reference_spp": s["reference"]["spp"],
            "configs": configs,
        }
    return {
        "localillum_version": report["localillum_version"],
        "mitsuba_version": report["mitsuba_version"],
        "scenes": scenes,
    }


def load_baselines(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise BadInputError(f"{path}: baselines file not found")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise BadInputError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("scenes"), dict):
        raise BadInputError(f"{path}: expected an object with a 'scenes' mapping")
    return data


def check_baselines(report: dict, baselines: dict) -> tuple[list[str], int]:
    """Regressions (one sentence each) and the number of metrics checked."""
    failures, checked = [], 0
    for s in report["scenes"]:
        base = baselines["scenes"].get(s["scene"])
        if base is None:
            continue
        if list(base.get("resolution", s["resolution"])) != list(s["resolution"]):
            failures.append(
                f"{s['scene']}: resolution {s['resolution']} differs from the "
                f"baseline's {base['resolution']} (re-record with --write-baselines)"
            )
            continue
        for r in s["results"]:
            b = base["configs"].get(r["label"])
            if b is None:
                continue
            for m, v in r["metrics"].items():
                if m not in b:
                    continue
                checked += 1
                ref, tol = b[m]["value"], b[m]["tolerance"]
                worse = (ref - v) if m in HIGHER_IS_BETTER else (v - ref)
                if worse > tol:
                    failures.append(
                        f"{s['scene']} {r['label']}: {m} = {v:.6g} vs baseline "
                        f"{ref:.6g} (tolerance {tol:.3g})"
                    )
    return failures, checked
