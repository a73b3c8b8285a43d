"""What a report recommends: per tolerance, the cheapest configuration that
meets it and its speed-up over Mitsuba's spp ladder at equal error.

For a tolerance ``{metric: bound, ...}`` (every bound must hold), the
recommended configuration is the one with the smallest median time among the
finite results whose metrics are all within their bounds. Its speed-up is

.. math::

    \\text{speed-up} = t_\\text{Mitsuba}(e) / t_\\text{config}

where ``e`` is the configuration's error in the tolerance's first metric and
``t_Mitsuba(e)`` the time Mitsuba's ``direct`` ladder needs to reach that
error, interpolated linearly in log(time)–log(error) between the two rungs
that bracket ``e`` on the ladder's lower envelope (the running minimum of the
error over the rungs sorted by time: a noisier rung never makes Mitsuba look
faster). Outside the ladder the speed-up is a bound, not extrapolated:

* ``e`` below the most accurate rung: Mitsuba needs *more* than that rung's
  time, so ``speedup_vs_mitsuba`` is that rung's time / t and
  ``speedup_bound`` is ``"at_least"``;
* ``e`` above the cheapest rung's error: Mitsuba at its cheapest rung is
  already more accurate, so the ratio is ``"at_most"``;
* no ladder, or a ladder without the metric: ``None``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from ..metrics import parse_bound

__all__ = [
    "DEFAULT_RECOMMEND_TOLERANCES",
    "ladder_time_at",
    "recommend",
    "parse_recommend",
    "recommendation_text",
]

#: the tolerances every report recommends for: about one, two and five
#: just-noticeable differences on average
DEFAULT_RECOMMEND_TOLERANCES: tuple[dict[str, float], ...] = (
    {"delta_e2000_mean": 1.0},
    {"delta_e2000_mean": 2.0},
    {"delta_e2000_mean": 5.0},
)


def ladder_time_at(ladder: Sequence[Mapping], metric: str, error: float):
    """(time [s], bound) Mitsuba's ladder needs to reach ``error`` in ``metric``.

    ``bound`` is ``"interpolated"``, ``"at_least"`` (``error`` is below every
    rung: the time is the most accurate rung's) or ``"at_most"`` (above every
    rung: the cheapest rung's time). ``(None, None)`` without usable rungs.
    """
    rungs = sorted(
        (float(x["time_s"]), float(x["metrics"][metric]))
        for x in ladder
        if x.get("metrics", {}).get(metric) is not None and float(x["time_s"]) > 0
    )
    if not rungs:
        return None, None
    env, best = [], math.inf  # lower envelope: error never rises with time
    for t, e in rungs:
        if e < best:
            best = e
            env.append((t, e))
    if error >= env[0][1]:
        return env[0][0], "at_most" if error > env[0][1] else "interpolated"
    if error < env[-1][1]:
        return env[-1][0], "at_least"
    for (t0, e0), (t1, e1) in zip(env, env[1:]):
        if e1 <= error <= e0:
            if e1 <= 0 or error <= 0 or e0 == e1:
                return t1, "interpolated"
            f = (math.log(error) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0))), "interpolated"
    return env[-1][0], "at_least"  # unreachable: the envelope brackets error


def _meets(metrics: Mapping[str, Any], tolerance: Mapping[str, float]) -> bool:
    from ..metrics import LOWER_IS_BETTER

    for metric, bound in tolerance.items():
        v = metrics.get(metric)
        if v is None or not math.isfinite(v):
            return False
        if not (v <= bound if LOWER_IS_BETTER.get(metric, True) else v >= bound):
            return False
    return True


def recommend(
    scene: Mapping[str, Any], tolerances: Iterable[Mapping[str, float]] | None = None
) -> list[dict[str, Any]]:
    """report.json's ``recommendations`` of one scene entry (module docs).

    One entry per tolerance, in order: ``tolerance``, ``label`` (None when no
    configuration meets it), ``time_s``, ``speedup_vs_mitsuba``,
    ``speedup_bound``, ``metric`` and ``error`` (the configuration's error that
    the speed-up is taken at), ``mitsuba_time_s`` (the ladder's time at that
    error) and ``same_as`` (labels of configurations with identical metrics).
    """
    out = []
    results = [r for r in scene.get("results", []) if r.get("finite", True)]
    for tol in DEFAULT_RECOMMEND_TOLERANCES if tolerances is None else tolerances:
        tol = {k: float(v) for k, v in tol.items()}
        metric = next(iter(tol))
        ok = [r for r in results if _meets(r["metrics"], tol)]
        entry: dict[str, Any] = {
            "tolerance": tol,
            "label": None,
            "time_s": None,
            "speedup_vs_mitsuba": None,
            "speedup_bound": None,
            "metric": metric,
            "error": None,
            "mitsuba_time_s": None,
            "same_as": [],
            "closest": None,
        }
        if not ok and results:  # what comes nearest, in the first metric
            from ..metrics import LOWER_IS_BETTER

            sign = 1.0 if LOWER_IS_BETTER.get(metric, True) else -1.0
            near = min(
                (r for r in results if r["metrics"].get(metric) is not None),
                key=lambda r: sign * float(r["metrics"][metric]),
                default=None,
            )
            if near is not None:
                entry["closest"] = {"label": near["label"], "error": float(near["metrics"][metric])}
        if ok:
            best = min(ok, key=lambda r: (float(r["time_s"]), r["label"]))
            e = float(best["metrics"][metric])
            t = float(best["time_s"])
            t_m, bound = ladder_time_at(scene.get("mitsuba_ladder", []), metric, e)
            entry.update(
                label=best["label"],
                time_s=t,
                error=e,
                mitsuba_time_s=t_m,
                speedup_bound=bound,
                speedup_vs_mitsuba=(t_m / t if t_m is not None and t > 0 else None),
                same_as=[
                    r["label"] for r in results if r is not best and r["metrics"] == best["metrics"]
                ],
            )
        out.append(entry)
    return out


def parse_recommend(items: Iterable[str] | None) -> list[dict[str, float]] | None:
    """``["delta_e2000_mean=0.5", "flip_mean=0.05,delta_e2000_mean=2"]`` → one
    tolerance per item (comma-separated bounds all hold); None: the defaults."""

    if not items:
        return None
    out = []
    for item in items:
        tol: dict[str, float] = {}
        for part in str(item).split(","):
            metric, v = parse_bound(part, "--recommend")
            tol[metric] = v
        out.append(tol)
    return out


def _tolerance_text(tol: Mapping[str, float]) -> str:
    from ..planner import METRIC_TITLES

    return " and ".join(f"{METRIC_TITLES.get(k, k)} ≤ {v:g}" for k, v in tol.items())


def recommendation_text(rec: Mapping[str, Any], number: int | None = None) -> str:
    """One sentence: ``for ΔE2000 mean ≤ 1 use #3 scene/… (12 ms, 8.1× faster than
    Mitsuba at equal error)``."""
    tol = _tolerance_text(rec["tolerance"])
    if rec["label"] is None:
        near = rec.get("closest")
        if near:
            return (
                f"for {tol}: no configuration meets it (the closest: {near['label']}, "
                f"{near['error']:.3g})"
            )
        return f"for {tol}: no configuration meets it"
    who = (f"#{number} " if number is not None else "") + rec["label"]
    s = rec["speedup_vs_mitsuba"]
    if s is None:
        speed = "no Mitsuba ladder to compare"
    else:
        word = {"at_least": "≥ ", "at_most": "≤ "}.get(rec["speedup_bound"], "")
        speed = (
            f"{word}{s:.3g}× faster than Mitsuba direct at equal error"
            if s >= 1 or word
            else f"{1 / s:.3g}× slower than Mitsuba direct at equal error"
        )
        if rec["speedup_bound"] == "at_least":
            speed += " (beyond the ladder's most accurate rung)"
        elif rec["speedup_bound"] == "at_most":
            speed += " (Mitsuba's cheapest rung is already as accurate)"
    same = f"; identical results: {', '.join(rec['same_as'])}" if rec.get("same_as") else ""
    return f"for {tol} use {who} ({rec['time_s'] * 1e3:.3g} ms, {speed}){same}"
