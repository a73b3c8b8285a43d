"""``tools/target_table.py``: the per-scene verdict "a local configuration is
at least as accurate as Mitsuba ``direct`` at 16 spp and no slower"."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

_TOOL = Path(__file__).resolve().parents[1] / "tools" / "target_table.py"
_spec = importlib.util.spec_from_file_location("target_table", _TOOL)
target_table = sys.modules.setdefault("target_table", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(target_table)


def _report(results, ladder):
    def res(label, t, de):
        m = {"delta_e2000_mean": de, "mean_ratio": 1.0}
        return {"label": label, "time_s": t, "finite": True, "metrics": m}

    return {
        "scenes": [
            {
                "scene": "/x/s.xml",
                "resolution": [48, 36],
                "timing_method": {"resolution": [96, 72]},
                "reference": {"spp": 128, "noise_floor": {"delta_e2000_mean": 0.5}},
                "results": [res(*r) for r in results],
                "mitsuba_ladder": [
                    {"spp": s, "time_s": t, "metrics": {"delta_e2000_mean": de}}
                    for s, t, de in ladder
                ],
            }
        ]
    }


LADDER = [(8, 0.05, 4.0), (16, 0.1, 3.0), (32, 0.2, 2.0)]


def test_dominates_with_the_cheapest_as_accurate_configuration():
    row = target_table.scene_row(
        _report([("a", 0.02, 5.0), ("b", 0.08, 2.9), ("c", 0.04, 3.0), ("d", 0.5, 1.0)], LADDER)
    )
    assert row["best"] == "d" and row["best_delta_e"] == 1.0
    assert row["as_accurate"] == "c" and row["dominates"] is True
    assert abs(row["speedup"] - 2.5) < 1e-12
    assert "**yes**: `c` 2.50× faster" in target_table.markdown([row])
    assert "| 96×72 (48×36) |" in target_table.markdown([row])  # timed frame (errors)


def test_as_accurate_but_slower_is_not_dominance():
    row = target_table.scene_row(_report([("a", 0.3, 2.0), ("b", 0.01, 9.0)], LADDER))
    assert row["dominates"] is False and row["as_accurate"] == "a"
    assert "no: `a` as accurate, 3.00× slower" in target_table.markdown([row])


def test_none_as_accurate():
    row = target_table.scene_row(_report([("a", 0.01, 3.5)], LADDER))
    assert row["dominates"] is False and row["as_accurate"] is None
    assert "no: best ΔE 3.50 > 3.00" in target_table.markdown([row])
    assert "0 of 1 scenes dominated" in target_table.markdown([row])


def test_non_finite_results_never_win():
    rep = _report([("nan", 0.001, 0.1), ("a", 0.2, 2.0)], LADDER)
    rep["scenes"][0]["results"][0]["finite"] = False
    row = target_table.scene_row(rep)
    assert row["best"] == "a" and row["dominates"] is False
