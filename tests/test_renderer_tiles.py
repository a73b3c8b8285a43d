"""Tiled rendering under a memory budget (localillum.renderer.tiles).

A frame rendered in pixel tiles and sample batches is bit-identical to the
same frame in one launch; a frame that cannot fit the budget is refused
before anything renders, with the estimate; launches stay short.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scenes import every_delta_light_scene

import localillum.renderer as R
from localillum import counters
from localillum.commands import main
from localillum.renderer import RenderConfig, plan_render, render
from localillum.renderer.tiles import (
    MIN_LAUNCH_LANE_SAMPLES,
    LaunchLimits,
    MemoryBudgetError,
    Schedule,
    parse_memory,
    plan_frame,
)
from localillum.scene.loader import load_scene

#: tiles of a prime number of pixels (rows split mid-way) and 2-sample batches
SMALL = LaunchLimits(lanes=37, samples=2, seconds=None)


@pytest.fixture(scope="module")
def gaussian(tmp_path_factory):
    """Three delta lights, Blinn-Phong, Mitsuba's default Gaussian film."""
    return load_scene(str(every_delta_light_scene(tmp_path_factory.mktemp("tiles"), 40, 30)))


@pytest.fixture(scope="module")
def ambient():
    return load_scene("builtin:spheres-ambient")


def _same(a, b) -> None:
    assert sorted(a.layers) == sorted(b.layers)
    for k in a.layers:
        assert np.array_equal(a.layers[k], b.layers[k]), k
    assert (a.variance is None) == (b.variance is None)
    if a.variance is not None:
        assert np.array_equal(a.variance, b.variance)


@pytest.mark.parametrize("spp", [1, 5])
def test_tiles_and_sample_batches_equal_one_launch(gaussian, spp):
    cfg = RenderConfig(layers="all", spp=spp, seed=3)
    whole = render(gaussian, cfg, limits=LaunchLimits.one_launch())
    tiled = render(gaussian, cfg, limits=SMALL)
    assert whole.tiling["launches"] == 1
    assert tiled.tiling["tiles"] == -(-40 * 30 // 37)
    assert tiled.tiling["launches"] == tiled.tiling["tiles"] * -(-spp // 2)
    _same(tiled, whole)


@pytest.mark.parametrize("spp", [1, 4])
def test_ambient_occlusion_is_tile_independent(ambient, spp):
    """AO draws from the pixel's own generator: the tile it falls in does
    not matter (PCG32(size, ...) would seed by position in the tile)."""
    cfg = RenderConfig(layers="all", spp=spp, ao_samples=3, resolution=(24, 16))
    _same(
        render(ambient, cfg, limits=SMALL), render(ambient, cfg, limits=LaunchLimits.one_launch())
    )


def test_gouraud_is_tile_independent():
    loaded = load_scene("builtin:coarse-sphere")
    cfg = RenderConfig(layers="all", shading="gouraud", spp=3, resolution=(24, 24))
    _same(render(loaded, cfg, limits=SMALL), render(loaded, cfg, limits=LaunchLimits.one_launch()))


def test_float64_blocks_beyond_the_sample_block(gaussian, monkeypatch):
    """Past SAMPLE_BLOCK samples the running sums go to float64 per block:
    tiles and batches (not aligned to blocks) still change nothing, and the
    values agree with the float32 sums to float precision."""
    cfg = RenderConfig(layers="all", spp=7, seed=1)
    narrow = render(gaussian, cfg, limits=LaunchLimits.one_launch())
    monkeypatch.setattr(R, "SAMPLE_BLOCK", 3)
    wide = render(gaussian, cfg, limits=LaunchLimits.one_launch())
    _same(render(gaussian, cfg, limits=SMALL), wide)
    for k in narrow.layers:  # 7 float32 additions vs 3 + 3 + 1 then float64
        scale = max(float(np.abs(narrow.layers[k]).max()), 1e-30)
        assert np.abs(wide.layers[k] - narrow.layers[k]).max() <= 1e-5 * scale, k


def test_a_memory_bound_frame_renders_in_tiles_that_fit(gaussian):
    """A budget with room for 5000 lanes next to the layers: tiles of at most
    5000 pixels, the same values as one launch."""
    cfg = RenderConfig(layers="all", spp=2, resolution=(128, 96))
    plan = plan_render(gaussian, cfg, max_memory=1 << 40)
    budget = plan.output_bytes + 5000 * plan.lane_bytes
    tiled = render(gaussian, cfg, max_memory=budget, limits=LaunchLimits(seconds=None))
    assert tiled.tiling["tiles"] == -(-128 * 96 // 5000) and tiled.tiling["tile_lanes"] <= 5000
    assert tiled.tiling["estimated_peak_bytes"] <= budget
    _same(tiled, render(gaussian, cfg, limits=LaunchLimits.one_launch()))
    with pytest.raises(MemoryBudgetError, match="needs at least"):
        render(gaussian, cfg, max_memory=plan.output_bytes + 100 * plan.lane_bytes)


def test_a_frame_over_the_budget_is_refused_before_rendering(gaussian):
    counters.reset()
    cfg = RenderConfig(layers="all", resolution=(16384, 16384))
    with pytest.raises(MemoryBudgetError, match=r"16384x16384 .* needs at least 24\.\d+ GB"):
        render(gaussian, cfg, max_memory=8 << 30)
    assert counters.counts().get("trace", 0) == 0  # nothing was traced
    with pytest.raises(MemoryBudgetError, match="memory budget is 8.59 GB"):
        plan_render(gaussian, cfg, max_memory=8 << 30)


def test_cli_refuses_with_exit_2_one_line_and_no_output(tmp_path, capsys):
    out = tmp_path / "big.exr"
    argv = ["render", "builtin:spheres", "--resolution", "16384x16384", "-o", str(out)]
    assert main([*argv, "--max-memory", "8G"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs at least" in err[0] and "--max-memory" in err[0]
    assert not out.exists() and not list(tmp_path.iterdir())
    assert main([*argv, "--max-memory", "lots"]) == 2
    assert "expected a size" in capsys.readouterr().err


def test_cli_spp_beyond_uint32_is_bad_input(tmp_path, capsys):
    out = tmp_path / "x.exr"
    with pytest.raises(SystemExit) as e:  # a usage error: the parser checks the bound
        main(["render", "builtin:spheres", "--spp", str(1 << 32), "-o", str(out)])
    assert e.value.code == 2
    assert "2^32 - 1" in capsys.readouterr().err and not out.exists()


def test_batch_job_over_the_budget_fails_alone(tmp_path):
    from localillum.batch import load_manifest, run_batch

    m = tmp_path / "m.toml"
    m.write_text('[[render]]\nscene = "builtin:spheres"\nresolution = ["16384x16384", "32x24"]\n')
    result = run_batch(load_manifest(m), tmp_path / "out", max_memory=8 << 30)
    status = {r["id"]: (r["status"], r["error"]) for r in result.jobs}
    big = next(v for k, v in status.items() if "16384" in k)
    small = next(v for k, v in status.items() if "32x24" in k)
    assert big[0] == "failed" and "needs at least" in big[1] and small == ("done", None)


#: (text, bytes): binary suffixes, decimal with B, plain bytes
MEMORY_SIZES = [
    ("8G", 8 << 30),
    ("8GiB", 8 << 30),
    ("8GB", 8 * 10**9),
    ("512M", 512 << 20),
    ("1.5g", 3 << 29),
    ("2000000000", 2 * 10**9),
]


@pytest.mark.parametrize("text,expected", MEMORY_SIZES)
def test_parse_memory(text, expected):
    assert parse_memory(text) == expected


@pytest.mark.parametrize("text", ["", "lots", "8X", "-1G", "1k", "nanG"])
def test_parse_memory_rejects(text):
    from localillum.errors import BadInputError

    with pytest.raises(BadInputError, match="--max-memory"):
        parse_memory(text)


def test_default_budget_honours_ulimit_v():
    """Under ``ulimit -v`` the budget is the room left in the address space."""
    limit = 6 << 30
    code = (
        "import resource, json;"
        f"resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}));"
        "from localillum.renderer.tiles import memory_budget, available_memory;"
        "print(json.dumps([available_memory(), memory_budget()]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    (avail, source), (budget, why) = json.loads(out.stdout)
    assert source == "ulimit -v" and 0 < avail < limit and budget == int(avail * 0.8)
    assert "ulimit -v" in why


def test_launches_follow_the_measured_rate():
    """The schedule sizes launches from the measured rate (no clock here:
    launch times are given)."""
    plan = plan_frame(2048, 2048, 64, 26, 23, 500, 0, 1 << 40)
    sched = Schedule(plan, LaunchLimits(seconds=0.5))
    first = next(sched.tiles())[1]
    batch = next(sched.batches(first))
    assert first * (batch[1] - batch[0]) <= sched.target
    done = first * (batch[1] - batch[0])
    sched.timed(done, 100.0)  # far too slow: shrink, at most 4x, not below the floor
    assert sched.target == max(done / 4, MIN_LAUNCH_LANE_SAMPLES)
    sched.timed(done, 1e6)  # slower still: the floor holds
    assert sched.target == MIN_LAUNCH_LANE_SAMPLES
    sched.timed(1000, 1e-6)  # far too fast: grow, at most 4x
    assert sched.target == 4 * MIN_LAUNCH_LANE_SAMPLES


def test_huge_spp_is_split_into_short_batches():
    """2e9 samples per pixel: every launch is bounded, never 2^32 lanes."""
    plan = plan_frame(384, 256, 2_000_000_000, 26, 23, 500, 0, 1 << 40)
    sched = Schedule(plan)
    start, lanes = next(sched.tiles())
    s0, s1 = next(sched.batches(lanes))
    assert lanes <= 384 * 256 and lanes * (s1 - s0) <= sched.target


def test_a_rest_of_at_most_half_a_tile_joins_the_last_tile():
    """1024×768 at 16 spp with 4 shadowed lights (cost 1): one launch where
    the 2^19-lane tile would have left a 2^18-lane rest (a launch traces its
    kernel again: ≈ 40 ms); 1024×1024 leaves a whole tile and stays two; the
    memory cap is never exceeded for it."""
    plan = plan_frame(1024, 768, 16, 26, 23, 500, 0, 1 << 40)
    sched = Schedule(plan)
    tiles = list(sched.tiles())
    assert tiles == [(0, 1024 * 768)]
    assert list(sched.batches(1024 * 768)) == [(0, 16)]
    sched = Schedule(plan_frame(1024, 1024, 16, 26, 23, 500, 0, 1 << 40))
    assert [lanes for _, lanes in sched.tiles()] == [1 << 19, 1 << 19]
    sched = Schedule(plan, LaunchLimits(lanes=1 << 19))  # the cap: no joining past it
    assert [lanes for _, lanes in sched.tiles()] == [1 << 19, 1 << 18]


def test_available_memory_is_read_again_after_its_ttl(monkeypatch):
    """/proc/meminfo is read once per :data:`AVAILABLE_MEMORY_TTL_S` (a batch
    of small frames read it 3 times a job), and read again after it: a fall
    in free memory shows within a quarter second."""
    from localillum.renderer import tiles

    clock = {"t": 1000.0}
    free = {"kib": 4 << 20}
    reads = []

    def fake_field(path, key):
        reads.append(path)
        return free["kib"] * 1024 if key == "MemAvailable:" else None

    monkeypatch.setattr(tiles.time, "monotonic", lambda: clock["t"])
    monkeypatch.setattr(tiles, "_kib_field", fake_field)
    monkeypatch.setattr(tiles, "_cgroup_free", lambda: None)
    monkeypatch.setattr(tiles, "_AVAILABLE", {})
    assert tiles.available_memory() == (4 << 30, "MemAvailable")
    free["kib"] = 1 << 20
    clock["t"] += 0.1
    assert tiles.available_memory() == (4 << 30, "MemAvailable")  # within the TTL
    assert len(reads) == 1
    clock["t"] += tiles.AVAILABLE_MEMORY_TTL_S
    assert tiles.available_memory() == (1 << 30, "MemAvailable")
    clock["t"] -= 5.0  # a clock that went back: read again, never trust the old answer
    free["kib"] = 2 << 20
    assert tiles.available_memory() == (2 << 30, "MemAvailable")
