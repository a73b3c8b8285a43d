"""``--model auto``: the cheapest configuration that meets an error tolerance.

1. **Scene analysis** (at a low calibration resolution): light types; whether
   any k_s > 0; whether anything can occlude a light from a visible surface
   (a render with shadows differs from one without); how coarse the meshes
   are against the highlight size (adjacent vertex normals vs the lobe's
   half-width); how far visible surfaces are from area lights (in light
   sizes). The analysis prunes the candidates and explains the choice.
2. **Calibration**: every candidate is rendered at the calibration
   resolution and compared with a cached Mitsuba reference (the error), and
   timed at the *full* resolution (the fastest of several warm runs: timing
   noise on a shared machine only ever adds; the cost a user pays).
   Results are cached per scene content.
3. **Choice**: the fastest candidate whose predicted error is within
   ``SAFETY`` × tolerance (margin for the low-resolution estimate); among
   candidates within ``TIME_TIE`` of it (timing noise) the simplest model
   wins (flat < Gouraud < Phong shading, no shadows < shadows, fewer AO /
   area samples) — model no more than the scene needs. "Within" allows
   twice the measured timing noise of both (median minus fastest run).

When nothing meets the tolerance the planner says so and names the closest
configuration; ``render`` then exits 1 unless ``--best-effort``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import BadInputError
from ..render import RenderConfig, render, render_many
from ..scene.loader import DEFAULT_AREA_SAMPLES, LoadedScene, load_scene

__all__ = [
    "TOLERANCE_METRICS",
    "DEFAULT_TOLERANCE",
    "parse_tolerance",
    "SceneAnalysis",
    "analyze",
    "Candidate",
    "Plan",
    "plan",
    "format_table",
    "no_slower",
]

TOLERANCE_METRICS = ("delta_e2000_mean", "flip_mean")
DEFAULT_TOLERANCE = ("delta_e2000_mean", 1.0)
#: long side of the calibration renders [pixels]
CALIBRATION_MAX_SIDE = 96
#: predicted error must be <= SAFETY x tolerance
SAFETY = 0.85
#: candidates this close in time count as equally fast
TIME_TIE = 1.2
#: reference spp for scenes with area or constant emitters
CALIBRATION_REFERENCE_SPP = 1024
AO_OPTIONS = (0, 4, 16, 64)
AREA_OPTIONS = (1, 4, 16, 64)
TIMING_RUNS = 5
SHADING_COST = {"flat": 0, "gouraud": 1, "phong": 2}


def parse_tolerance(text: str | None) -> tuple[str, float]:
    """``"delta_e2000_mean=1.0"`` → ``("delta_e2000_mean", 1.0)``."""
    if text is None:
        return DEFAULT_TOLERANCE
    metric, sep, value = str(text).partition("=")
    metric = metric.strip()
    if not sep or metric not in TOLERANCE_METRICS:
        raise BadInputError(
            f"--tolerance {text!r}: expected METRIC=VALUE with METRIC one of "
            f"{', '.join(TOLERANCE_METRICS)}"
        )
    try:
        v = float(value)
    except ValueError:
        raise BadInputError(f"--tolerance {text!r}: {value!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise BadInputError(f"--tolerance {text!r}: the value must be finite and > 0")
    return metric, v


# --------------------------------------------------------------------------- analysis


@dataclass
class SceneAnalysis:
    light_kinds: list[str]
    has_specular: bool
    all_meshes: bool
    has_occluders: bool
    coarse_for_highlight: bool
    max_normal_step_deg: float
    min_lobe_halfwidth_deg: float
    area_distance_in_sizes: float | None
    notes: list[str] = field(default_factory=list)


def _lobe_halfwidth_deg(alpha: float) -> float:
    """Half-width at half maximum of cos^α [deg] (∞ for α = 0)."""
    if alpha <= 0:
        return 180.0
    return math.degrees(math.acos(0.5 ** (1.0 / alpha)))


def _normal_step_deg(shape) -> float:
    """Largest angle between the vertex normals of a triangle's corners [deg]."""
    import drjit as dr
    import mitsuba as mi

    F = shape.face_count()
    fi = shape.face_indices(dr.arange(mi.UInt32, F))
    if shape.has_vertex_normals():
        n = [np.asarray(shape.vertex_normal(fi[k]).numpy()).reshape(3, -1).T for k in range(3)]
    else:  # faceted: the normal jumps across every edge; use the face's own size instead
        return 180.0
    n = [x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12) for x in n]
    c = np.minimum.reduce([np.sum(n[0] * n[1], 1), np.sum(n[1] * n[2], 1), np.sum(n[0] * n[2], 1)])
    return float(np.degrees(np.arccos(np.clip(np.min(c), -1, 1)))) if F else 0.0


def analyze(low: LoadedScene, resolution: tuple[int, int] | None = None) -> SceneAnalysis:
    """Scene analysis at the calibration ``resolution`` (see module docs)."""
    kinds = sorted(low.light_kinds)
    all_meshes = all(s.is_mesh() for s in low.shapes)
    spec = [m for m in low.materials if m.has_specular]
    lobe = min((_lobe_halfwidth_deg(m.alpha) for m in spec), default=180.0)
    step = max(
        (
            _normal_step_deg(s)
            for s, m in zip(low.shapes, low.materials)
            if s.is_mesh() and m.has_specular
        ),
        default=0.0,
    )
    a, nb = render_many(
        low,
        [
            RenderConfig(shadows=True, resolution=resolution),
            RenderConfig(shadows=False, resolution=resolution),
        ],
    )
    a, b = a.beauty, nb.beauty
    occluders = not np.array_equal(a, b)
    area_d = None
    if "area" in kinds:
        from ..shading.lights import AreaSampleLight

        pts = [x.position for x in low.lights() if isinstance(x, AreaSampleLight)]
        size = float(np.max(np.ptp(np.array(pts), axis=0))) if len(pts) > 1 else 1.0
        out = nb
        p = out.layers["position"][out.layers["depth"] > 0].reshape(-1, 3)
        if len(p):
            d = np.min(np.linalg.norm(p[:, None, :] - np.array(pts)[None, :, :], axis=-1))
            area_d = float(d / max(size, 1e-9))
    notes = [f"lights: {', '.join(kinds)}"]
    notes.append("specular materials" if spec else "no specular material: specular code omitted")
    notes.append(
        "occluders between lights and visible surfaces"
        if occluders
        else "nothing occludes any light: shadows cannot change the image"
    )
    coarse = bool(spec) and step > lobe
    if spec and all_meshes:
        notes.append(
            f"largest normal step across a triangle {step:.1f}° vs highlight half-width "
            f"{lobe:.1f}°: " + ("coarse for its highlight" if coarse else "fine enough")
        )
    if not all_meshes:
        notes.append("analytic shapes: only Phong shading")
    if area_d is not None:
        notes.append(f"nearest visible surface {area_d:.2f} area-light sizes from the light")
    return SceneAnalysis(
        kinds, bool(spec), all_meshes, occluders, coarse, step, lobe, area_d, notes
    )


# --------------------------------------------------------------------------- candidates


@dataclass
class Candidate:
    config: RenderConfig
    area_samples: int | None
    error: float = math.nan
    metrics: dict = field(default_factory=dict)
    time_s: float = math.nan
    time_noise_s: float = 0.0
    passed: bool = False
    #: render-time settings of the plan (full resolution, seed)
    resolution: tuple[int, int] | None = None
    seed: int = 0

    @property
    def full_config(self) -> RenderConfig:
        """The configuration as the plan renders it (full resolution)."""
        return self.at(self.resolution)

    def at(self, resolution) -> RenderConfig:
        return replace(
            self.config,
            resolution=resolution,
            seed=self.seed,
            area_samples=self.area_samples or DEFAULT_AREA_SAMPLES,
        )

    @property
    def label(self) -> str:
        s = f"{self.config.shading}/{'shadows' if self.config.shadows else 'no-shadows'}"
        if self.config.ao_samples:
            s += f"/ao{self.config.ao_samples}"
        if self.area_samples:
            s += f"/area{self.area_samples}"
        return s

    @property
    def complexity(self) -> tuple:
        return (
            SHADING_COST[self.config.shading],
            int(self.config.shadows),
            self.config.ao_samples,
            self.area_samples or 0,
        )


def _candidates(an: SceneAnalysis) -> list[Candidate]:
    shadings = ("flat", "gouraud", "phong") if an.all_meshes else ("phong",)
    shadows = (False, True) if an.has_occluders else (False,)
    ao = AO_OPTIONS if "ambient" in an.light_kinds else (0,)
    area = AREA_OPTIONS if "area" in an.light_kinds else (None,)
    return [
        Candidate(RenderConfig(shading=s, shadows=sh, ao_samples=a), k)
        for s, sh, a, k in itertools.product(shadings, shadows, ao, area)
    ]


@dataclass
class Plan:
    scene: str
    metric: str
    tolerance: float
    analysis: SceneAnalysis
    candidates: list[Candidate]  # sorted by time
    chosen: Candidate | None
    runner_up: Candidate | None  # the most accurate failing candidate no slower than the choice
    closest: Candidate
    calibration_resolution: tuple[int, int]
    cached: bool

    @property
    def met(self) -> bool:
        return self.chosen is not None

    def summary(self) -> str:
        m = {"delta_e2000_mean": "ΔE2000 mean", "flip_mean": "ꟻLIP mean"}[self.metric]
        if self.chosen is None:
            c = self.closest
            return (
                f"auto: no configuration meets {m} <= {self.tolerance:g} on {self.scene}; "
                f"closest is {c.label} ({m} {c.error:.3g}, {c.time_s * 1e3:.1f} ms)"
            )
        c = self.chosen
        s = (
            f"auto: chose {c.label} (predicted {m} {c.error:.3g} <= {self.tolerance:g}, "
            f"{c.time_s * 1e3:.1f} ms)"
        )
        if self.runner_up is not None:
            r = self.runner_up
            s += f"; runner-up {r.label} failed ({m} {r.error:.3g}, {r.time_s * 1e3:.1f} ms)"
        else:
            s += "; no configuration as fast failed"
        return s

    def attributes(self) -> dict[str, str]:
        a = {
            "localillum.auto.metric": self.metric,
            "localillum.auto.tolerance": repr(self.tolerance),
            "localillum.auto.summary": self.summary(),
        }
        if self.chosen is not None:
            a["localillum.auto.choice"] = self.chosen.label
            a["localillum.auto.predicted_error"] = repr(self.chosen.error)
        if self.runner_up is not None:
            a["localillum.auto.runner_up"] = f"{self.runner_up.label} ({self.runner_up.error:.4g})"
        return a


def format_table(p: Plan) -> str:
    """The whole candidate table (``--explain``)."""
    lines = [
        f"{p.scene}: calibration {p.calibration_resolution[0]}x"
        f"{p.calibration_resolution[1]} against Mitsuba, timing at full resolution"
        + (" (cached)" if p.cached else "")
    ]
    lines += [f"  analysis: {n}" for n in p.analysis.notes]
    lines.append(f"  {'configuration':28s} {'time [ms]':>9s} {p.metric:>17s}  verdict")
    for c in p.candidates:
        mark = "CHOSEN" if c is p.chosen else ("pass" if c.passed else "fail")
        lines.append(f"  {c.label:28s} {c.time_s * 1e3:9.2f} {c.error:17.4g}  {mark}")
    lines.append("  " + p.summary())
    return "\n".join(lines)


def _cache_path(key: str) -> Path:
    from .. import cache

    return cache.entry_path("planner", key, ".json")


def _read_cache(key: str, labels: list[str]) -> dict | None:
    """The cached calibration of every candidate (verified: :mod:`localillum.cache`),
    or None when absent or not what this plan needs."""
    from .. import cache

    def check(data) -> str | None:
        if not isinstance(data, dict):
            return "not an object"
        for label in labels:
            d = data.get(label)
            if not isinstance(d, dict):
                return f"no entry for {label!r}"
            numbers = [d.get(k) for k in ("error", "time_s", "time_noise_s")]
            metrics = d.get("metrics")
            if not isinstance(metrics, dict):
                return f"{label!r} has no metrics"
            if not all(cache.finite_number(x) for x in numbers + list(metrics.values())):
                return f"{label!r} has a missing or non-finite number"
        return None

    return cache.read_json("planner", key, check)


def _write_cache(key: str, cands: list) -> None:
    from .. import cache

    cache.write_json(
        "planner",
        key,
        {
            c.label: {
                "error": c.error,
                "time_s": c.time_s,
                "time_noise_s": c.time_noise_s,
                "metrics": c.metrics,
            }
            for c in cands
        },
    )


def _time_all(cands: list, loaded: LoadedScene) -> None:
    """Warm every candidate, then time them round-robin (so a change in the
    machine's load hits all alike): ``time_s`` is the fastest run (noise only
    adds time), ``time_noise_s`` the median minus the fastest."""
    runs: dict[int, list[float]] = {id(c): [] for c in cands}
    for c in cands:
        render(loaded, c.full_config)
    for _ in range(TIMING_RUNS):
        for c in cands:
            t0 = time.perf_counter()
            render(loaded, c.full_config)
            runs[id(c)].append(time.perf_counter() - t0)
    for c in cands:
        ts = sorted(runs[id(c)])
        c.time_s = ts[0]
        c.time_noise_s = ts[len(ts) // 2] - ts[0]


def no_slower(c, ref) -> bool:
    """``c`` costs no more than ``ref`` within timing noise."""
    return c.time_s <= TIME_TIE * ref.time_s + 2.0 * (c.time_noise_s + ref.time_noise_s)


def plan(
    spec: str | LoadedScene,
    *,
    resolution: tuple[int, int] | None = None,
    tolerance=DEFAULT_TOLERANCE,
    seed: int = 0,
    use_cache: bool = True,
) -> Plan:
    """Analyse, calibrate and choose (see module docs)."""
    import mitsuba as mi

    from .. import __version__
    from .metrics import compute_metrics
    from .references import get_reference, is_delta_only

    metric, tol = tolerance
    full = spec if isinstance(spec, LoadedScene) else load_scene(spec)
    spec = full.label
    w, h = full.resolution(resolution)
    s = min(1.0, CALIBRATION_MAX_SIDE / max(w, h))
    low_res = (max(8, round(w * s)), max(8, round(h * s)))
    an = analyze(full, low_res)
    cands = _candidates(an)
    for c in cands:
        c.resolution, c.seed = (w, h), seed
    key = hashlib.sha256(
        json.dumps(
            [
                full.source.content_hash(),
                [w, h],
                list(low_res),
                metric,
                seed,
                [c.label for c in cands],
                mi.__version__,
                __version__,
                mi.variant(),
                "planner-v3",
            ]
        ).encode()
    ).hexdigest()[:32]
    data = _read_cache(key, [c.label for c in cands]) if use_cache else None
    cached = False
    if data is not None:
        for c in cands:
            d = data[c.label]
            c.error, c.time_s, c.time_noise_s, c.metrics = (
                d["error"],
                d["time_s"],
                d["time_noise_s"],
                d["metrics"],
            )
        cached = True
    else:
        spp = 1 if is_delta_only(full) else CALIBRATION_REFERENCE_SPP
        ref = get_reference(full, spp, seed, resolution=low_res)
        outs = render_many(full, [c.at(low_res) for c in cands])
        for c, o in zip(cands, outs):
            c.metrics = compute_metrics(o.beauty, ref.image)
            c.error = c.metrics[metric]
        _time_all(cands, full)
        if use_cache:
            _write_cache(key, cands)
    for c in cands:
        c.passed = c.error <= SAFETY * tol
    cands.sort(key=lambda c: (c.time_s, c.complexity))
    passing = [c for c in cands if c.passed]
    chosen = None
    if passing:
        tied = [c for c in passing if no_slower(c, passing[0])]
        chosen = min(tied, key=lambda c: (c.complexity, c.time_s))
    runner = None
    if chosen is not None:
        # the most accurate failing candidate that is no slower (within timing noise):
        # what one would have liked to pick
        cheaper_failed = [c for c in cands if not c.passed and no_slower(c, chosen)]
        runner = min(cheaper_failed, key=lambda c: c.error) if cheaper_failed else None
    closest = min(cands, key=lambda c: (c.error, c.time_s))
    return Plan(spec, metric, tol, an, cands, chosen, runner, closest, low_res, cached)
