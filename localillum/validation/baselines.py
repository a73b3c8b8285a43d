"""Accuracy regression baselines: record a report's metrics, fail when one grows.

``validation/baselines.json`` stores, per **scene identity** (the content
hash of the scene, :meth:`LoadedScene.content_hash`, so ``./scene.xml``, an
absolute path and ``scene.xml`` are one scene and an edited scene is another)
and per configuration label, each metric's value and tolerance. The gate
fails when it checks nothing: a scene of the run without a baseline entry, a
configuration missing on either side, a resolution, reference spp or seed
that differs, or a baselines file that matches no scene of the run.

Tolerances are in each metric's own units. For an error metric ``m`` with
value ``v`` it is derived from the reference's noise floor (the same metric
between two references of different seeds), not guessed:

.. math:: \\tau_m = k\\,\\mathrm{floor}_m + r\\,|v| + a_m

with ``k = 3`` (three noise floors), ``r = 10⁻³`` (float32 / LLVM drift
across machines) and a tiny absolute ``a_m`` for a floor of exactly 0
(delta-light scenes, whose reference is deterministic). The z-test pass
fraction ``p`` is a proportion of ``N`` pixels, so its tolerance is ``k``
binomial standard errors, never less than ``k`` pixels:

.. math:: \\tau_p = k \\max\\left(\\sqrt{p(1-p)/N},\\ 1/N\\right)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import BadInputError
from .metrics import LOWER_IS_BETTER

__all__ = [
    "FORMAT",
    "make_baselines",
    "check_baselines",
    "load_baselines",
    "write_baselines",
    "tolerance",
    "pass_fraction_tolerance",
]

#: baselines.json format (2: keyed by content hash)
FORMAT = 2
NOISE_FLOORS = 3.0
REL_DRIFT = 1e-3
#: absolute drift of an error metric whose noise floor is 0 [the metric's units]
ABS_DRIFT = {
    "rmse": 1e-6,
    "relmse": 1e-6,
    "smape": 1e-5,
    "delta_e2000_mean": 1e-3,
    "delta_e2000_p95": 1e-3,
    "delta_e2000_p99": 1e-3,
    "delta_e2000_worst_feature": 1e-3,
    "mean_ratio": 1e-4,
    "flip_mean": 1e-4,
    "flip_p99": 1e-4,
}
PASS_FRACTION = "ztest_pass_fraction"
#: the bias metric: better the closer to 1
BIAS = "mean_ratio"


def pass_fraction_tolerance(p: float, pixels: int) -> float:
    """``NOISE_FLOORS`` binomial standard errors of a pass fraction ``p`` of
    ``pixels`` pixels, at least ``NOISE_FLOORS`` pixels (in [0, 1] units)."""
    n = max(int(pixels), 1)
    q = min(max(float(p), 0.0), 1.0)
    return min(NOISE_FLOORS * max(math.sqrt(q * (1.0 - q) / n), 1.0 / n), 1.0)


def tolerance(metric: str, value: float, floor: float, pixels: int) -> float:
    """The tolerance of ``metric`` at ``value`` (module docs), in its units."""
    if metric == PASS_FRACTION:
        return pass_fraction_tolerance(value, pixels)
    if metric == BIAS:  # a ratio: its noise floor is the references' ratio's distance to 1
        return NOISE_FLOORS * abs(floor - 1.0) + REL_DRIFT + ABS_DRIFT[BIAS]
    return NOISE_FLOORS * abs(floor) + REL_DRIFT * abs(value) + ABS_DRIFT.get(metric, 1e-6)


def _lower_is_better(metric: str) -> bool:
    return LOWER_IS_BETTER.get(metric, True)


def make_baselines(report: dict) -> dict:
    """Baselines from a validate report (every scene, every configuration)."""
    scenes = {}
    for s in report["scenes"]:
        floors = s["reference"]["noise_floor_all"]
        w, h = s["resolution"]
        configs = {}
        for r in s["results"]:
            configs[r["label"]] = {
                m: {
                    "value": v,
                    "tolerance": tolerance(m, v, floors.get(m, 1.0 if m == BIAS else 0.0), w * h),
                }
                for m, v in r["metrics"].items()
            }
        scenes[s["content_hash"]] = {
            "scene": s["scene"],
            "resolution": s["resolution"],
            "reference_spp": s["reference"]["spp"],
            "seed": s["seed"],
            "configs": configs,
        }
    return {
        "format": FORMAT,
        "localillum_version": report["localillum_version"],
        "mitsuba_version": report["mitsuba_version"],
        "scenes": scenes,
    }


def load_baselines(path: str | Path) -> dict:
    """Read and check a baselines file (bad input: not found, not JSON, old format)."""
    p = Path(path)
    if not p.is_file():
        raise BadInputError(f"{path}: baselines file not found")
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise BadInputError(f"{path}: cannot read baselines ({e})") from None
    except json.JSONDecodeError as e:
        raise BadInputError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("scenes"), dict):
        raise BadInputError(f"{path}: expected an object with a 'scenes' mapping")
    if data.get("format") != FORMAT:
        raise BadInputError(
            f"{path}: baselines format {data.get('format', 1)!r}, expected {FORMAT} (keyed by "
            "scene content hash); re-record with validate --write-baselines"
        )
    for key, b in data["scenes"].items():
        if not isinstance(b, dict) or not isinstance(b.get("configs"), dict):
            raise BadInputError(f"{path}: scene {key!r} has no 'configs' mapping")
    return data


def write_baselines(path: str | Path, baselines: dict) -> None:
    """Write ``baselines`` atomically (a failed write leaves the old file)."""
    from ..outputs.files import atomic_output

    with atomic_output(path) as f:
        f.write((json.dumps(baselines, indent=1) + "\n").encode())


def _check_metric(where: str, m: str, v, b: dict) -> str | None:
    ref, tol = b["value"], b["tolerance"]
    if m == BIAS and v is None and ref is None:  # both lit against a black reference
        return None
    if not (isinstance(v, (int, float)) and math.isfinite(v)):
        return f"{where}: {m} = {v!r} is not a finite number"
    if m == BIAS:
        worse = abs(v - 1.0) - abs(ref - 1.0)
    else:
        worse = (v - ref) if _lower_is_better(m) else (ref - v)
    if worse > tol:
        return f"{where}: {m} = {v:.6g} vs baseline {ref:.6g} (tolerance {tol:.3g})"
    return None


def check_baselines(report: dict, baselines: dict) -> tuple[list[str], int]:
    """Regressions and unchecked items (one sentence each) and the number of
    metrics checked. Every scene of the report must have an entry, with the
    same resolution, reference spp, seed and configurations."""
    failures: list[str] = []
    checked = 0
    entries = baselines["scenes"]
    for s in report["scenes"]:
        name, key = s["scene"], s.get("content_hash")
        base = entries.get(key) if key else None
        if base is None:
            failures.append(
                f"{name}: no baseline for this scene (content hash {str(key)[:16]}); "
                "record one with validate --write-baselines"
            )
            continue
        mismatch = False
        for field, ours in (
            ("resolution", list(s["resolution"])),
            ("reference_spp", s["reference"]["spp"]),
            ("seed", s.get("seed")),
        ):
            theirs = base.get(field)
            if theirs is not None and (list(theirs) if field == "resolution" else theirs) != ours:
                mismatch = True
                failures.append(
                    f"{name}: {field} {ours} differs from the baseline's {theirs} "
                    "(run with the baseline's settings or re-record)"
                )
        if mismatch:
            continue
        results = {r["label"]: r for r in s["results"]}
        for label in sorted(set(base["configs"]) - set(results)):
            failures.append(f"{name}: baseline configuration {label} was not run")
        for label, r in results.items():
            b = base["configs"].get(label)
            if b is None:
                failures.append(f"{name}: configuration {label} has no baseline (re-record)")
                continue
            for m, bm in b.items():
                if m not in r["metrics"]:
                    failures.append(f"{name} {label}: metric {m} of the baseline is missing")
                    continue
                checked += 1
                f = _check_metric(f"{name} {label}", m, r["metrics"][m], bm)
                if f:
                    failures.append(f)
    if checked == 0:
        failures.append(
            "the baselines matched no scene of this run: 0 metrics checked "
            f"(baselines hold {len(entries)} scene(s))"
        )
    return failures, checked
