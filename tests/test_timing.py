"""localillum.timing: the median's distribution-free confidence interval,
the quartiles, and rounds that go on until every median is resolved."""

from __future__ import annotations

import numpy as np
import pytest

import localillum.timing as timing_mod
from localillum.timing import MIN_CI_RUNS, Resolve, Timing, median_ci, time_interleaved

#: published order statistics of the 95 % CI of the median (Conover 1999,
#: Table A3 / the binomial(n, 1/2) law): n → (lower, upper), 1-based
CONOVER_95 = {
    # below 6 runs no pair of order statistics reaches 95 %: min–max
    5: (1, 5),
    6: (1, 6),  # P(B = 0) · 2 = 3.1 % ≤ 5 %
    9: (2, 8),
    10: (2, 9),
    20: (6, 15),
    30: (10, 21),
}
#: simulated coverage must reach the nominal 95 % less the simulation's own
#: standard error (≈ 0.7 % at 2000 trials) times three
COVERAGE_MIN = 0.95 - 3 * 0.0049


@pytest.mark.parametrize("n, ranks", sorted(CONOVER_95.items()))
def test_median_ci_is_the_published_order_statistics(n, ranks):
    x = tuple(float(v) for v in range(1, n + 1))[::-1]  # unsorted on purpose
    assert median_ci(x) == (float(ranks[0]), float(ranks[1]))


def test_median_ci_covers_the_true_median(rng):
    # exponential runs (a skewed, timing-like law): true median ln 2
    hits = 0
    trials = 2000
    for _ in range(trials):
        lo, hi = median_ci(tuple(rng.exponential(1.0, 15)))
        hits += lo <= np.log(2) <= hi
    assert hits / trials >= COVERAGE_MIN


def test_quartiles_ci_and_report_keys():
    t = Timing(cold=5.0, times=(3.0, 1.0, 2.0, 10.0, 2.5))
    assert t.quartiles == (2.0, 3.0)
    assert t.ci == (1.0, 10.0)  # 5 runs: the whole range, not resolved
    d = t.to_dict()
    assert (d["q1_s"], d["q3_s"], d["ci_low_s"], d["ci_high_s"]) == (2.0, 3.0, 1.0, 10.0)
    assert d["resolved"] is None  # no rule was asked
    assert Timing(1.0, (2.0,)).quartiles == (2.0, 2.0)


def test_overlap_is_on_the_medians_intervals():
    a = Timing(0.0, tuple(np.linspace(1.0, 1.1, 12)))
    b = Timing(0.0, tuple(np.linspace(1.05, 1.2, 12)))
    c = Timing(0.0, tuple(np.linspace(1.5, 1.6, 12)))
    assert a.overlaps(b) and b.overlaps(a) and not a.overlaps(c)


class _Clock:
    """A fake perf_counter: each case call advances it by the case's next duration."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def _cases(clock, durations):
    def make(seq):
        it = iter(seq)

        def fn():
            clock.now += next(it)

        return fn

    return {k: make(v) for k, v in durations.items()}


def test_resolve_repeats_only_the_unresolved_cases(monkeypatch, rng):
    clock = _Clock()
    monkeypatch.setattr(timing_mod.time, "perf_counter", clock)
    steady = [0.010] * 100  # every run the same: resolved at the minimum
    noisy = list(0.010 * (1 + rng.uniform(0, 1, 100)))  # ±50 %: needs many runs
    calls = {"steady": 0, "noisy": 0}
    cases = _cases(clock, {"steady": steady, "noisy": noisy})
    counted = {
        k: (lambda f=f, k=k: calls.__setitem__(k, calls[k] + 1) or f()) for k, f in cases.items()
    }
    t = time_interleaved(counted, 3, resolve=Resolve(rel_ci=0.2, max_runs=60, budget_s=1e9))
    # the fewest runs with a 95 % interval (6), not the 3 asked: min–max of 3
    # runs covers the median only 75 % of the time
    assert t["steady"].runs == MIN_CI_RUNS == 6 and t["steady"].resolved is True
    assert t["noisy"].runs > 6 and t["noisy"].ci_rel <= 0.2 and t["noisy"].resolved is True
    assert calls == {"steady": 7, "noisy": t["noisy"].runs + 1}  # + the cold run


def test_resolve_stops_at_max_runs_and_says_so(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(timing_mod.time, "perf_counter", clock)
    wild = [0.01, 1.0] * 50  # bimodal: the median's interval never narrows
    t = time_interleaved(_cases(clock, {"w": wild}), 3, resolve=Resolve(0.01, 9, 1e9))
    assert t["w"].runs == 9 and t["w"].resolved is False
    assert t["w"].to_dict()["resolved"] is False


def test_resolve_stops_at_the_budget(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(timing_mod.time, "perf_counter", clock)
    wild = [0.01, 1.0] * 50
    t = time_interleaved(_cases(clock, {"w": wild}), 2, resolve=Resolve(0.01, 90, 3.0))
    # 2 minimum runs then rounds until ≥ 3 s of runs: far fewer than 90
    assert 2 < t["w"].runs < 10 and t["w"].resolved is False
