"""``--model auto``: the cheapest configuration that meets every error tolerance.

Built on the sweep engine (:mod:`localillum.validation.sweep`):

1. **Scene analysis** (:func:`~.sweep.analyze`) at the calibration
   resolution (:data:`~.sweep.CALIBRATION_MAX_SIDE` on the long side): light
   kinds, specular materials, occluders (a render with shadows differs from
   one without), meshes too coarse for their highlights. It prunes the
   candidates (:func:`~.sweep.auto_candidates`) and explains the choice.
2. **Calibration**: every candidate rendered at the calibration resolution
   (traced G-buffers shared) and compared with a cached Mitsuba reference;
   timed at the *full* resolution as a user renders it, warm, interleaved
   round-robin (:func:`~.sweep.time_candidates`): at least
   :data:`TIMING_RUNS` runs, more until each median's 95 % confidence
   interval is within 5 % of it or the budget is spent (:data:`RESOLVE`),
   the spread kept. Results are cached per scene content.
3. **Choice**: a candidate passes when *every* criterion holds with margin,
   ``metric <= SAFETY × tolerance`` (the calibration is a low-resolution
   estimate). The default criteria are a mean and a tail
   (:data:`DEFAULT_TOLERANCES`): a small shadow or highlight is a tiny
   fraction of the pixels, so a mean alone trades it away. Of the passing
   candidates, the fastest wins; but the timing cannot tell apart those
   whose medians' confidence intervals overlap the fastest's
   (:func:`as_fast`): of these the most accurate is chosen (smallest worst
   metric / tolerance ratio; then the simplest model), and the summary names
   them. The **runner-up** is the cheapest candidate that failed, with the
   criterion it failed.

When nothing passes the planner says so and names the closest candidate
(smallest worst metric / tolerance ratio); ``render`` then exits 1 unless
``--best-effort``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from ..errors import BadInputError
from ..scene.loader import LoadedScene, load_scene
from ..timing import Resolve, Timing
from . import sweep
from .metrics import ALL_METRICS, LOWER_IS_BETTER, parse_bound

__all__ = [
    "TOLERANCE_METRICS",
    "DEFAULT_TOLERANCES",
    "SAFETY",
    "parse_tolerances",
    "Scored",
    "Plan",
    "plan",
    "format_table",
    "as_fast",
]

#: metrics a tolerance may bound (every lower-is-better sweep metric)
TOLERANCE_METRICS = tuple(m for m in ALL_METRICS if LOWER_IS_BETTER.get(m, False))
#: a mean and a tail criterion: ΔE2000 1 is about one just-noticeable
#: difference on average; no feature (3 or more 8-connected pixels, each
#: significantly different from the reference: a line one pixel wide is one)
#: may reach ΔE2000 10 (a clearly different colour: a missing shadow or
#: highlight is 20–100)
DEFAULT_TOLERANCES: Mapping[str, float] = {
    "delta_e2000_mean": 1.0,
    "delta_e2000_worst_feature": 10.0,
}
#: predicted error must be <= SAFETY × tolerance
SAFETY = 0.85
#: warm timing runs per candidate (at least)
TIMING_RUNS = 5
#: further rounds until each median is resolved to 5 % (or the budget)
RESOLVE = Resolve(rel_ci=0.05, max_runs=30, budget_s=30.0)
#: names in sentences
METRIC_TITLES = {
    "rmse": "RMSE",
    "relmse": "relMSE",
    "smape": "SMAPE",
    "delta_e2000_mean": "ΔE2000 mean",
    "delta_e2000_p95": "ΔE2000 p95",
    "delta_e2000_p99": "ΔE2000 p99",
    "delta_e2000_worst_feature": "ΔE2000 worst feature",
    "flip_mean": "ꟻLIP mean",
    "flip_p99": "ꟻLIP p99",
}


def parse_tolerances(texts: Iterable[str] | str | None) -> dict[str, float]:
    """``["delta_e2000_mean=1", "flip_p99=0.5"]`` → ``{metric: value}``.

    None or empty: :data:`DEFAULT_TOLERANCES`. Given tolerances replace the
    defaults: exactly the criteria named are required.
    """
    if texts is None:
        return dict(DEFAULT_TOLERANCES)
    if isinstance(texts, str):
        texts = [texts]
    out: dict[str, float] = {}
    for text in texts:
        metric, v = parse_bound(text, "--tolerance", TOLERANCE_METRICS, positive=True)
        if metric in out:
            raise BadInputError(f"--tolerance {text!r}: {metric} is given twice")
        out[metric] = v
    return out or dict(DEFAULT_TOLERANCES)


# --------------------------------------------------------------------------- results


@dataclass
class Scored:
    """A candidate with its calibration metrics and full-resolution timing."""

    candidate: sweep.Candidate
    metrics: dict[str, float]
    timing: Timing
    tolerances: Mapping[str, float]

    @property
    def label(self) -> str:
        return self.candidate.label

    @property
    def config(self):
        """The configuration at the plan's full resolution and seed."""
        return self.candidate.config

    @property
    def time_s(self) -> float:
        return self.timing.warm

    @property
    def time_noise_s(self) -> float:
        return self.timing.noise

    @property
    def failed_on(self) -> list[str]:
        """The criteria this candidate misses (``metric > SAFETY × tolerance``)."""
        return [m for m, t in self.tolerances.items() if not self.metrics[m] <= SAFETY * t]

    @property
    def passed(self) -> bool:
        return not self.failed_on

    @property
    def ratio(self) -> float:
        """The worst metric / tolerance ratio (<= SAFETY passes every criterion)."""
        return max(self.metrics[m] / t for m, t in self.tolerances.items())

    def describe(self, metrics: Iterable[str] | None = None) -> str:
        ms = list(self.tolerances) if metrics is None else list(metrics)
        crit = ", ".join(
            f"{METRIC_TITLES.get(m, m)} {self.metrics[m]:.3g}"
            + (" ≤ " if self.metrics[m] <= SAFETY * self.tolerances[m] else " > ")
            + f"{SAFETY * self.tolerances[m]:.3g}"
            for m in ms
        )
        t = self.timing
        return f"{crit}; {t.warm * 1e3:.1f} ms [{t.min * 1e3:.1f}–{t.max * 1e3:.1f}]"


def as_fast(c: Scored, ref: Scored) -> bool:
    """The timing does not resolve ``c`` as slower than ``ref``: the 95 %
    confidence intervals of their medians overlap (or ``c`` is faster)."""
    return c.time_s <= ref.time_s or c.timing.overlaps(ref.timing)


@dataclass
class Plan:
    scene: str
    tolerances: dict[str, float]
    analysis: sweep.SceneAnalysis
    candidates: list[Scored]  # sorted by time
    chosen: Scored | None
    runner_up: Scored | None  # the cheapest candidate that failed
    closest: Scored
    calibration_resolution: tuple[int, int]
    cached: bool
    #: the other passing candidates as fast as the choice within timing resolution
    as_fast_as_chosen: tuple[Scored, ...] = ()

    @property
    def met(self) -> bool:
        return self.chosen is not None

    def criteria(self) -> str:
        return " and ".join(
            f"{METRIC_TITLES.get(m, m)} <= {t:g}" for m, t in self.tolerances.items()
        )

    def summary(self) -> str:
        """One line: the choice (or that none passes) and the runner-up."""
        margin = f"(each at most {SAFETY:g} × its tolerance at {self._calib()})"
        if self.chosen is None:
            c = self.closest
            return (
                f"auto: no configuration meets {self.criteria()} on {self.scene} {margin}; "
                f"closest is {c.label} ({c.describe()})"
            )
        c = self.chosen
        s = f"auto: chose {c.label} for {self.criteria()} {margin}: {c.describe()}"
        if self.as_fast_as_chosen:
            s += (
                "; as fast within timing resolution (95 % intervals of the medians "
                "overlap), less accurate: "
                + ", ".join(f"{o.label} ({o.describe()})" for o in self.as_fast_as_chosen)
            )
        r = self.runner_up
        if r is not None:
            s += f"; runner-up (the cheapest that failed): {r.label} ({r.describe(r.failed_on)})"
        else:
            s += "; every candidate passes"
        return s

    def _calib(self) -> str:
        w, h = self.calibration_resolution
        return f"{w}x{h}"

    def attributes(self) -> dict[str, str]:
        a = {
            "localillum.auto.tolerances": json.dumps(self.tolerances),
            "localillum.auto.safety": repr(SAFETY),
            "localillum.auto.summary": self.summary(),
        }
        if self.chosen is not None:
            a["localillum.auto.choice"] = self.chosen.label
            a["localillum.auto.predicted"] = json.dumps(
                {m: self.chosen.metrics[m] for m in self.tolerances}
            )
        if self.runner_up is not None:
            a["localillum.auto.runner_up"] = self.runner_up.label
        return a


def format_table(p: Plan) -> str:
    """The candidate table (``--explain``); the summary line is apart (:meth:`Plan.summary`)."""
    w, h = p.calibration_resolution
    lines = [
        f"{p.scene}: calibration {w}x{h} against Mitsuba, timing at full resolution "
        f"(median of at least {TIMING_RUNS} warm interleaved runs, until its 95 % interval "
        f"is within {RESOLVE.rel_ci:.0%} or {RESOLVE.budget_s:g} s)"
        + (" (cached)" if p.cached else "")
    ]
    lines += [f"  analysis: {n}" for n in p.analysis.notes]
    ms = list(p.tolerances) + [sweep.BIAS_METRIC]  # the bias beside the criteria
    head = "".join(f" {m:>22s}" for m in ms)
    lines.append(
        f"  {'configuration':44s} {'time [ms]':>9s} {'95% CI [ms]':>15s} "
        f"{'min–max [ms]':>15s} {'runs':>4s}{head}  verdict"
    )
    for c in p.candidates:
        mark = "CHOSEN" if c is p.chosen else ("pass" if c.passed else "fail")
        if c in p.as_fast_as_chosen:
            mark += " (as fast)"
        lo, hi = c.timing.ci
        ci = f"{lo * 1e3:.2f}–{hi * 1e3:.2f}"
        spread = f"{c.timing.min * 1e3:.2f}–{c.timing.max * 1e3:.2f}"
        vals = "".join(
            f" {'–':>22s}" if c.metrics.get(m) is None else f" {c.metrics[m]:22.4g}" for m in ms
        )
        lines.append(
            f"  {c.label:44s} {c.time_s * 1e3:9.2f} {ci:>15s} {spread:>15s} "
            f"{c.timing.runs:4d}{vals}  {mark}"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------- cache


def _read_cache(key: str, labels: list[str]) -> dict | None:
    """The cached calibration of every candidate (verified by
    :mod:`localillum.cache`: key, schema, finite numbers, every label with
    its metrics and timing), or None when absent or not what this plan needs."""
    from .. import cache

    def check(data) -> str | None:
        if not isinstance(data, dict):
            return "not an object"
        for label in labels:
            d = data.get(label)
            if not isinstance(d, dict):
                return f"no entry for {label!r}"
            metrics, times = d.get("metrics"), d.get("times_s")
            if not isinstance(metrics, dict) or not isinstance(times, list) or not times:
                return f"{label!r} has no metrics or timing"
            numbers = [d.get("cold_s"), *times, *metrics.values()]
            if not all(cache.finite_number(x) for x in numbers):
                return f"{label!r} has a missing or non-finite number"
        return None

    data = cache.read_json("planner", key, check)
    return None if data is None else {k: data[k] for k in labels}


def _write_cache(key: str, scored: list[Scored]) -> None:
    from .. import cache

    cache.write_json(
        "planner",
        key,
        {
            s.label: {
                "metrics": s.metrics,
                "cold_s": s.timing.cold,
                "times_s": list(s.timing.times),
                "resolved": s.timing.resolved,
            }
            for s in scored
        },
    )


# --------------------------------------------------------------------------- plan


def plan(
    spec: str | LoadedScene,
    *,
    resolution: tuple[int, int] | None = None,
    tolerances: Mapping[str, float] | None = None,
    seed: int = 0,
    use_cache: bool = True,
) -> Plan:
    """Analyse, calibrate and choose (see module docs)."""
    import mitsuba as mi

    from .. import __version__
    from .references import get_reference

    tol = dict(DEFAULT_TOLERANCES if tolerances is None else tolerances)
    bad = [m for m in tol if m not in TOLERANCE_METRICS]
    if bad:
        raise BadInputError(f"tolerance on {bad[0]!r}: choose from {', '.join(TOLERANCE_METRICS)}")
    full = spec if isinstance(spec, LoadedScene) else load_scene(spec)
    label = full.label
    w, h = full.resolution(resolution)
    low_res = sweep.downscale((w, h), sweep.CALIBRATION_MAX_SIDE)
    an = sweep.analyze(full, low_res)
    cands = [c.at((w, h), seed) for c in sweep.auto_candidates(an)]
    labels = [c.label for c in cands]
    key = hashlib.sha256(
        json.dumps(
            [
                full.content_hash(),
                [w, h],
                list(low_res),
                seed,
                labels,
                TIMING_RUNS,
                RESOLVE.to_dict(),
                mi.__version__,
                __version__,
                mi.variant(),
                "planner-v5",
            ]
        ).encode()
    ).hexdigest()[:32]
    data = _read_cache(key, labels) if use_cache else None
    cached = data is not None
    if data is None:
        spp = sweep.reference_spp(an.delta_only)
        bar = sweep.stage(label, "references", len(full.emitters))
        try:
            ref = get_reference(
                full, spp, seed, resolution=low_res, progress=lambda _k: bar.update(1)
            )
        finally:
            bar.close()
        metrics = {}
        bar = sweep.stage(label, "configurations", len(cands))
        try:
            for ev in sweep.evaluate(
                full,
                [c.at(low_res, seed) for c in cands],
                ref,
                deterministic=an.delta_only,
                exact_rtol=sweep.exact_tolerance(full),
                on_done=lambda: bar.update(1),
            ):
                metrics[ev.candidate.label] = ev.metrics
        finally:
            bar.close()
        timings, _ = sweep.time_candidates(full, cands, TIMING_RUNS, resolve=RESOLVE)
        data = {
            c.label: {
                "metrics": metrics[c.label],
                "cold_s": timings[c.label].cold,
                "times_s": timings[c.label].times,
                "resolved": timings[c.label].resolved,
            }
            for c in cands
        }
    scored = [
        Scored(
            c,
            dict(data[c.label]["metrics"]),
            Timing(
                float(data[c.label]["cold_s"]),
                tuple(data[c.label]["times_s"]),
                data[c.label].get("resolved"),
            ),
            tol,
        )
        for c in cands
    ]
    if use_cache and not cached:
        _write_cache(key, scored)
    scored.sort(key=lambda c: (c.time_s, c.candidate.complexity))
    passing = [c for c in scored if c.passed]
    chosen, tied = None, []
    if passing:
        tied = [c for c in passing if as_fast(c, passing[0])]
        chosen = min(tied, key=lambda c: (c.ratio, c.candidate.complexity, c.time_s))
    failed = [c for c in scored if not c.passed]
    runner = failed[0] if failed else None  # sorted by time: the cheapest failure
    closest = min(scored, key=lambda c: (c.ratio, c.time_s))
    others = tuple(c for c in tied if c is not chosen)
    return Plan(label, tol, an, scored, chosen, runner, closest, low_res, cached, others)
