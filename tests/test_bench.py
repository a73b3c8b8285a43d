"""Tests of localillum.bench: it runs and writes a complete report.

A benchmark is not a test: nothing here asserts on a timing. The smoke mode
(64×64, one run, every section and both subprocess probes) checks that the
benchmark completes and that its JSON has every field the issue asks for.
"""

from __future__ import annotations

import argparse
import json
import math

import pytest

from localillum import bench
from localillum.commands import bench as bench_command
from localillum.errors import BadInputError


def _args(**kw):
    base = dict(quick=False, smoke=False, output=None, variant=None)
    return argparse.Namespace(**{**base, **kw})


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    assert bench_command.run(_args(smoke=True, output=str(out))) == 0
    return json.loads(out.read_text())


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def test_report_has_machine_and_versions(smoke):
    for key in ("localillum_version", "mitsuba_version", "drjit_version", "numpy_version"):
        assert isinstance(smoke[key], str)
    m = smoke["machine"]
    assert m["cpu_count"] >= 1 and isinstance(m["platform"], str)
    assert smoke["variant"] == "llvm_ad_rgb" and smoke["mode"] == "smoke"
    assert smoke["settings"]["runs"] >= 1


def test_kernel_rows_compare_with_the_oracle(smoke):
    rows = smoke["kernel"]
    assert [r["lights"] for r in rows] == list(bench.BENCH_CONFIGS["smoke"].kernel_lights)
    for r in rows:
        for key in ("jit_warm_s", "jit_cold_s", "numpy_warm_s", "speedup_vs_numpy"):
            assert _finite(r[key]) and r[key] > 0, key
        assert r["light_loop"] in ("unroll", "loop", "mixed")
        assert r["max_rel_diff"] < 1e-3  # the same numbers as the oracle


def test_light_loop_and_specialization_rows(smoke):
    strategies = {(r["lights"], r["light_loop"]) for r in smoke["light_loops"]}
    for c in bench.BENCH_CONFIGS["smoke"].loop_lights:
        assert {(c, "unroll"), (c, "loop")} <= strategies
    assert len(smoke["specialization"]) >= 4
    for s in smoke["specialization"]:
        assert _finite(s["gain"]) and s["max_rel_diff"] == 0.0  # same values
        assert s["ops_specialized"] <= s["ops_generic"]


def test_frame_section(smoke):
    fr = smoke["frame"]
    assert fr["lights"] == 4 and fr["resolution"] == [64, 64]
    names = [r["name"] for r in fr["rows"]]
    assert any("Mitsuba direct, one emitter" in n for n in names)
    assert any("1 spp" in n for n in names)
    assert all(_finite(r["time_s"]) for r in fr["rows"])
    for key in ("noshadow_vs_equal", "shadow_vs_equal", "shadow_over_single"):
        assert _finite(fr["ratios"][key])
    # noise-free: the local frame equals Mitsuba one emitter at a time
    assert fr["accuracy"]["local_vs_equal_max_rel"] <= 1e-4
    assert fr["accuracy"]["generic_kernel_max_abs_diff"] == 0.0


def test_scaling_compile_and_memory(smoke):
    cells = {(r["width"], r["lights"]) for r in smoke["scaling"]["pixel_light"]}
    cfg = bench.BENCH_CONFIGS["smoke"]
    assert {(s, c) for s in cfg.scaling_sizes for c in cfg.scaling_lights} <= cells
    comp = smoke["compile"]["rows"]
    assert {r["light_loop"] for r in comp} == {"auto", "unroll", "loop"}
    assert all(r["disk_cache_hits"] == 0 and r["compile_s"] > 0 for r in comp)
    assert len(smoke["compile"]["frame"]) == 2
    mem = smoke["memory"]
    assert mem["size"] == [96, 54] and mem["peak_rss_bytes"] > 10**7
    assert "skipped" in smoke["cuda"]


def test_memory_refusal_of_a_16k_frame_under_8_gib(smoke):
    ref = smoke["memory"]["refusal"]
    assert ref["size"] == [16384, 16384] and ref["status"] == 2  # refused, exit 2
    assert ref["peak_rss_bytes"] < ref["limit_bytes"] < ref["estimated_output_bytes"]
    assert ref["max_lanes_under_limit"] == 0


def test_spp_ladder_against_mitsuba(smoke):
    lad = smoke["spp_ladder"]
    cfg = bench.BENCH_CONFIGS["smoke"]
    assert [r["spp"] for r in lad["rows"]] == list(cfg.ladder_spp)
    assert lad["film_filter"] == "gaussian" and lad["resolution"] == list(cfg.ladder_size)
    for r in lad["rows"]:
        for key in ("local_s", "mitsuba_s", "speedup", "local_readback_s", "local_cold_s"):
            assert _finite(r[key]) and r[key] > 0, key
        # the floor: the frame's primary and shadow rays alone
        assert _finite(r["rays_s"]) and r["local_over_rays"] == r["local_s"] / r["rays_s"]
    # both estimate the same Gaussian-filtered image: the means agree (noise
    # of 2 spp over 768 pixels is ~1 %; a wrong filter weight is far more)
    assert lad["mean_rel_diff_at_top_spp"] < 0.05


def test_sweep_section_loads_once_and_traces_once(smoke):
    sw = smoke["sweep"]
    assert sw["jobs"] == bench.BENCH_CONFIGS["smoke"].sweep_jobs == len(sw["exponents"])
    assert sw["counts"]["load_scene"] == 1 and sw["counts"]["trace"] == 1
    assert sw["singles"]["runs"] == sw["jobs"] and sw["startup"]["runs"] == sw["jobs"]
    for key in ("sweep_cold_s", "sweep_warm_s", "singles_net_s", "gain_cold", "gain_warm"):
        assert _finite(sw[key]) and sw[key] > 0, key
    assert 0 < sw["trace_share"]["share"] < 1.5 and "fresh process" in sw["method"]


def test_load_counts_per_command(smoke):
    rows = {r["command"]: r for r in smoke["loads"]}
    assert set(rows) == set(bench.BENCH_CONFIGS["smoke"].load_commands)
    for r in rows.values():
        assert r["status"] == 0, r
        assert r["load_scene"] == r["scenes"] and r["loads_per_scene"] == 1.0, r
        assert r["trace"] >= 1


def test_exr_table_covers_every_compression(smoke):
    from localillum.outputs.exr import COMPRESSIONS, DEFAULT_COMPRESSION

    ex = smoke["exr"]
    rows = {r["compression"]: r for r in ex["rows"]}
    assert set(rows) == set(COMPRESSIONS) and ex["default"] == DEFAULT_COMPRESSION
    for name, r in rows.items():
        assert _finite(r["write_s_per_mp"]) and _finite(r["mb_per_mp"]) and r["mb_per_mp"] > 0
        assert r["lossless"] == (name != "dwaa"), name
    assert rows["none"]["ratio"] < 1.0 < rows["zip"]["ratio"]  # headers make none < 1
    # beauty, ambient, diffuse, specular, emission, position, normal, albedo (× 3), depth, coverage
    assert _finite(ex["readback_s_per_mp"]) and ex["channels"] == 8 * 3 + 2


def test_targets_are_listed_with_pass_or_not_measured(smoke):
    keys = [t["key"] for t in smoke["targets"]]
    assert set(keys) <= {k for k, *_ in bench.TARGETS} and len(keys) == len(set(keys))
    # the smoke mode has no 64..512-light rows: those two targets are left out
    expected = {k for k, *_ in bench.TARGETS} - {"pixel_light_64_512", "compile_512_vs_8"}
    assert set(keys) == expected
    for t in smoke["targets"]:
        assert t["pass"] in (True, False, None) and isinstance(t["target"], str)
        assert t["measured"] is None or _finite(t["measured"])


def test_table_is_printed(smoke):
    text = bench.format_report(smoke)
    for words in (
        "shading kernel alone",
        "full frame",
        "scaling",
        "targets",
        "memory",
        "spp ladder",
        "sweep",
        "scene loads",
        "EXR write",
        "whole processes",
        "sweep in whole processes",
        "start-up to the first pixel",
        "per layer set",
    ):
        assert words in text


def test_add_parser_adds_the_bench_command():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    bench_command.add_parser(sub)
    args = p.parse_args(["bench", "--quick", "-o", "b.json", "--variant", "llvm_ad_rgb"])
    assert args.command == "bench" and args.quick and args.output == "b.json"
    assert args.variant == "llvm_ad_rgb" and not args.smoke


def test_bad_output_is_bad_input(tmp_path):
    with pytest.raises(BadInputError, match="json"):
        bench_command.run(_args(smoke=True, output=str(tmp_path / "bench.txt")))
    with pytest.raises(BadInputError, match="does not exist"):
        bench_command.run(_args(smoke=True, output=str(tmp_path / "missing" / "bench.json")))


def test_bench_scene_has_the_four_delta_light_types():
    from localillum.scene.loader import load_scene

    loaded = load_scene("builtin:three-spheres")
    assert sorted(type(x).__name__ for x in loaded.lights()) == [
        "DirectionalLight",
        "PointLight",
        "PointLight",
        "SpotLight",
    ]
    assert len(loaded.emitter_keys) == 4


def test_small_frame_section_against_mitsuba_direct(smoke):
    sf = smoke["small_frame"]
    assert sf["resolution"] == [48, 48]
    cases = {r["case"]: r for r in sf["rows"]}
    assert set(cases) == {"local", "direct_1spp", "direct_4spp", "direct_16spp"}
    assert cases["direct_4spp"]["ratio_vs_direct_4spp"] == 1.0
    for r in cases.values():
        assert r["runs"] >= 5 and r["min_s"] <= r["q1_s"] <= r["median_s"] <= r["q3_s"]
    assert _finite(sf["local_vs_direct_4spp"])
    keys = {t["key"] for t in smoke["targets"]}
    assert "small_frame_vs_direct4" in keys


def test_process_rows_render_and_mitsuba_side_by_side(smoke):
    pr = smoke["process"]
    cfg = bench.BENCH_CONFIGS["smoke"]
    assert pr["resolution"] == list(cfg.process_size) and pr["small_resolution"] == [8, 8]
    assert pr["spp"] == cfg.process_spp and pr["lights"] == 4
    rows = {r["case"]: r for r in pr["rows"]}
    assert set(rows) == {"local", "mitsuba_equal", "mitsuba_all"}
    for r in rows.values():
        assert _finite(r["full_s"]) and r["full_s"] > 0 and _finite(r["small_s"])
        assert r["net_s"] == r["full_s"] - r["small_s"] and r["exr_bytes"] > 0
        assert r["full"]["runs"] == r["small"]["runs"] == cfg.process_runs
    # the same image in all three processes: the per-emitter sum is the scene
    # (a missing emitter is ~10 % or more), localillum's within its material fit
    means = {k: r["mean_beauty"] for k, r in rows.items()}
    assert abs(means["mitsuba_equal"] / means["mitsuba_all"] - 1) < 0.1, means
    assert abs(means["local"] / means["mitsuba_equal"] - 1) < 0.1, means
    assert _finite(pr["ratios"]["whole_mitsuba_equal_over_local"])
    assert "net =" in pr["method"] and "interleaved" in pr["method"]


def test_process_scene_files_hold_one_emitter_each(tmp_path):
    from localillum.bench.process import process_scene

    full, singles = process_scene(tmp_path)
    assert full.read_text().count("<emitter") == 4
    assert [p.read_text().count("<emitter") for p in singles] == [1, 1, 1, 1]
    kinds = sorted(p.read_text().split('<emitter type="')[1].split('"')[0] for p in singles)
    assert kinds == ["directional", "point", "point", "spot"]


def test_batch_process_rows(smoke):
    bp = smoke["batch_process"]
    cfg = bench.BENCH_CONFIGS["smoke"]
    assert bp["jobs"] == cfg.sweep_jobs == len(bp["exponents"]) and bp["runs"] == cfg.process_runs
    assert bp["render_s"]["runs"] == bp["jobs"]
    for key in ("batch_s", "batch_one_job_s", "renders_total_s", "render_small_s", "gain"):
        assert _finite(bp[key]) and bp[key] > 0, key
    assert bp["gain"] == bp["renders_total_s"] / bp["batch_s"]
    n = bp["jobs"]
    assert bp["marginal_per_job_s"] == (bp["batch_s"] - bp["batch_one_job_s"]) / (n - 1)
    assert bp["marginal_over_single"] is None or _finite(bp["marginal_over_single"])


def test_startup_stages_to_the_first_pixel(smoke):
    st = smoke["startup"]
    names = [s["stage"] for s in st["stages"]]
    for words in (
        "import numpy",
        "import drjit",
        "import mitsuba",
        "localillum.commands",
        "variant",
        "plugin registration",
        "scene load",
        "first frame",
    ):
        assert any(words in n for n in names), words
    assert names[-1].startswith("second frame")
    assert all(s["median_s"] >= 0 and s["runs"] == st["runs"] for s in st["stages"])
    assert st["to_first_pixel_s"] == sum(s["median_s"] for s in st["stages"][:-1]) > 0


def test_exr_size_per_layer_set(smoke):
    sets = {r["layers"]: r for r in smoke["exr"]["layer_sets"]}
    assert list(sets) == ["default", "default,normal,depth", "all"]
    # beauty + coverage; + normal, depth; every layer
    assert [r["channels"] for r in sets.values()] == [4, 8, 26]
    assert sets["default"]["bytes"] < sets["default,normal,depth"]["bytes"] < sets["all"]["bytes"]
    assert all(r["lossless"] and _finite(r["write_s_per_mp"]) for r in sets.values())


def test_process_children_run_this_checkout(tmp_path):
    """``python -m`` puts the working folder first on ``sys.path``: the bench's
    children start in this checkout's root, or a ``localillum`` folder where
    the bench was started from would be what they time."""
    from pathlib import Path

    import localillum
    from localillum.bench import process

    assert Path(process._CWD) / "localillum" / "__init__.py" == Path(localillum.__file__)


def test_scale_rows_of_loads_and_per_emitter_references(smoke):
    s = smoke["scale"]
    assert [r["lights"] for r in s["load"]] == [50, 100]
    assert all(_finite(r["load_s"]) and _finite(r["ratio_to_mitsuba"]) for r in s["load"])
    refs = s["per_emitter_reference"]
    assert [r["lights"] for r in refs] == [4, 8]
    assert all(_finite(r["per_light_ms"]) and _finite(r["speedup"]) for r in refs)
