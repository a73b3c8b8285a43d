"""Recommendations (validation/report/recommend.py), merged rows, the RGBE
viewer encoding and the chart's y span: pure functions on hand-made entries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from localillum.errors import BadInputError
from localillum.validation.report.assets import merged_results, rgbe_decode, rgbe_pixels
from localillum.validation.report.recommend import (
    DEFAULT_RECOMMEND_TOLERANCES,
    ladder_time_at,
    parse_recommend,
    recommend,
    recommendation_text,
)

#: a ladder whose error halves as the time quadruples (MC: error ∝ time^-1/2)
LADDER = [
    {"spp": 1, "time_s": 0.01, "metrics": {"delta_e2000_mean": 8.0}},
    {"spp": 4, "time_s": 0.04, "metrics": {"delta_e2000_mean": 4.0}},
    {"spp": 16, "time_s": 0.16, "metrics": {"delta_e2000_mean": 2.0}},
]


def _result(label, t, de, kind="model", **extra):
    return {
        "label": label,
        "kind": kind,
        "time_s": t,
        "finite": True,
        "metrics": {"delta_e2000_mean": de, "flip_mean": de / 10, **extra},
    }


def test_ladder_time_interpolated_log_log():
    # 2.83 = 8 / 2^1.5 lies halfway (in log) between 4 and 2: t = sqrt(0.04 · 0.16)
    t, bound = ladder_time_at(LADDER, "delta_e2000_mean", 4.0 / math.sqrt(2.0))
    assert bound == "interpolated" and t == pytest.approx(math.sqrt(0.04 * 0.16))
    assert ladder_time_at(LADDER, "delta_e2000_mean", 4.0) == (pytest.approx(0.04), "interpolated")


def test_ladder_bounds_outside_and_noisy_rungs():
    assert ladder_time_at(LADDER, "delta_e2000_mean", 1e-5) == (0.16, "at_least")
    assert ladder_time_at(LADDER, "delta_e2000_mean", 20.0) == (0.01, "at_most")
    assert ladder_time_at([], "delta_e2000_mean", 1.0) == (None, None)
    # a slower rung that is noisier than a faster one never makes Mitsuba look faster
    noisy = [*LADDER[:2], {"spp": 8, "time_s": 0.08, "metrics": {"delta_e2000_mean": 5.0}}]
    noisy.append(LADDER[2])
    assert ladder_time_at(noisy, "delta_e2000_mean", 3.0)[0] == pytest.approx(
        ladder_time_at(LADDER, "delta_e2000_mean", 3.0)[0]
    )


def test_recommend_the_cheapest_within_each_tolerance():
    scene = {
        "results": [
            _result("exact", 0.05, 1e-5, kind="implementation"),
            _result("fast", 0.01, 3.0),
            _result("fast-twin", 0.011, 3.0),
            _result("mid", 0.02, 1.5),
            _result("broken", 0.001, 0.1) | {"finite": False},
        ],
        "mitsuba_ladder": LADDER,
    }
    recs = recommend(scene)
    assert [r["tolerance"] for r in recs] == list(DEFAULT_RECOMMEND_TOLERANCES)
    one, two, five = recs
    assert one["label"] == "exact" and one["speedup_bound"] == "at_least"
    assert one["speedup_vs_mitsuba"] == pytest.approx(0.16 / 0.05)
    # 1.5 is below the ladder's best rung (2.0): a lower bound from that rung's time
    assert two["label"] == "mid" and two["speedup_bound"] == "at_least"
    assert two["speedup_vs_mitsuba"] == pytest.approx(0.16 / 0.02)
    assert five["label"] == "fast" and five["same_as"] == ["fast-twin"]
    t_m = ladder_time_at(LADDER, "delta_e2000_mean", 3.0)[0]
    assert 0.04 < t_m < 0.16 and five["speedup_vs_mitsuba"] == pytest.approx(t_m / 0.01)
    assert "use #2 fast" in recommendation_text(five, 2) and "×" in recommendation_text(five, 2)


def test_recommend_none_meets_names_the_closest_and_several_bounds_all_hold():
    scene = {"results": [_result("a", 0.01, 3.0), _result("b", 0.02, 2.5)], "mitsuba_ladder": []}
    (rec,) = recommend(scene, [{"delta_e2000_mean": 1.0}])
    assert rec["label"] is None and rec["closest"] == {"label": "b", "error": 2.5}
    assert "no configuration meets it" in recommendation_text(rec)
    (rec,) = recommend(scene, [{"delta_e2000_mean": 5.0, "flip_mean": 0.26}])
    assert rec["label"] == "b" and rec["speedup_vs_mitsuba"] is None  # a's ꟻLIP 0.3 > 0.26


def test_parse_recommend():
    assert parse_recommend(None) is None
    assert parse_recommend(["delta_e2000_mean=0.5,flip_p99=0.2"]) == [
        {"delta_e2000_mean": 0.5, "flip_p99": 0.2}
    ]
    with pytest.raises(BadInputError, match=r"unknown metric .delta_e. \(known: rmse"):
        parse_recommend(["delta_e=1"])
    with pytest.raises(BadInputError, match="not a number"):
        parse_recommend(["rmse=x"])


def test_merged_results_groups_identical_metrics_fastest_first():
    rs = [_result("s", 0.02, 3.0), _result("n", 0.01, 3.0), _result("o", 0.01, 2.0)]
    assert [[r["label"] for r in g] for g in merged_results(rs)] == [["n", "s"], ["o"]]
    impl = _result("i", 0.01, 3.0, kind="implementation")  # another kind: its own row
    assert len(merged_results([*rs, impl])) == 3


def test_rgbe_round_trip_within_half_a_percent():
    rng = np.random.default_rng(7)
    x = rng.random((5, 7, 3)) * np.array([1e-3, 10.0, 300.0])
    x[0, 0] = 0.0
    x[0, 1] = [-1.0, 0.5, 0.25]  # negative: stored as 0
    y = rgbe_decode(rgbe_pixels(x))
    # black stays black; a negative channel is stored as 0 (decoded within the step)
    assert y[0, 0].tolist() == [0.0, 0.0, 0.0] and 0 <= y[0, 1, 0] <= 0.004 * 0.5
    top = np.clip(x, 0, None).max(axis=-1, keepdims=True)
    assert np.all(np.abs(y - np.clip(x, 0, None)) <= 0.004 * top + 1e-300)


def test_chart_y_axis_spans_the_model_points_not_the_implementation_check():
    import matplotlib.pyplot as plt

    from localillum.validation.report.chart import chart_layout

    scene = {
        "scene": "s",
        "resolution": [8, 8],
        "reference": {"noise_floor": {"delta_e2000_mean": 0.0}},
        "results": [
            _result("exact", 0.05, 6e-6, kind="implementation"),
            _result("m1", 0.01, 3.0),
            _result("m2", 0.02, 1.5),
        ],
        "mitsuba_ladder": LADDER,
    }
    layout = chart_layout(scene)
    lo, hi = layout["figure"].axes[0].get_ylim()
    plt.close(layout["figure"])
    assert lo > 0.1 and hi > 8.0  # the models and the ladder fill the axis
    assert layout["clipped"] == [1]  # the check sits on the floor, its value in the title


def test_terminal_summary_shows_the_bias_next_to_delta_e():
    from localillum.validation.report.terminal import scene_summary

    entry = {
        "scene": "s",
        "resolution": [8, 6],
        "results": [_result("a", 0.01, 2.0, mean_ratio=1.386), _result("b", 0.02, 1.0)],
        "mitsuba_ladder": [{"spp": 1, "time_s": 0.01, "metrics": {"delta_e2000_mean": 9.0,
                                                                   "flip_mean": 0.5,
                                                                   "mean_ratio": 0.97}}],
    }  # fmt: skip
    lines = scene_summary(entry)
    head = next(x for x in lines if "configuration" in x)
    assert head.index("ΔE2000") < head.index(" ratio ") < head.index("ꟻLIP")
    assert "1.386" in next(x for x in lines if " a " in x)
    assert "–" in next(x for x in lines if " b " in x)  # no bias recorded: a dash
    assert "0.970" in next(x for x in lines if "Mitsuba direct 1 spp" in x)


def test_per_light_note_says_an_exact_scene_is_exact():
    """Found: on an exact scene the per-light table said only "bias 0.0 %"."""
    from localillum.validation.report.assets import _per_light_rows

    light = {"emitter": "key", "kind": "point", "radiance_share": 1.0, "rmse": 1e-7,
             "error_share": 1.0}  # fmt: skip
    entry = {"per_light": {"label": "x", "additive": True, "lights": [{**light, "bias": 3e-7}]}}
    assert "Every light is exact here" in _per_light_rows(entry)[0]
    entry["per_light"]["lights"][0]["bias"] = 0.05
    assert "exact" not in _per_light_rows(entry)[0]
