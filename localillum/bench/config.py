"""Sizes and repetitions of the benchmark modes, and the issue's targets."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BenchConfig", "BENCH_CONFIGS", "TARGETS"]

#: ``(key, description, comparison, threshold)`` of the issue's targets.
TARGETS = (
    ("kernel_vs_numpy_8", "shading kernel vs NumPy oracle, 1 MP x 8 lights", ">=", 50.0),
    ("frame_noshadow_vs_equal", "frame, no shadows, vs Mitsuba equal quality", ">=", 10.0),
    ("frame_shadow_vs_equal", "frame, shadows, vs Mitsuba equal quality", ">=", 4.0),
    ("frame_shadow_vs_single", "frame, shadows, time / Mitsuba 1-spp all lights", "<=", 1.2),
    ("frame_noise_free", "frame, shadows, max rel. diff. to Mitsuba equal quality", "<=", 1e-4),
    ("pixel_light_64_512", "time per pixel·light, max/min over 64..512 lights", "<=", 1.5),
    ("compile_512_vs_8", "compile time, 512 lights / 8 lights", "<=", 2.0),
    ("rss_4k_gb", "peak RSS of a 3840x2160 render [GB = 1e9 B]", "<=", 3.0),
    (
        "spp16_vs_mitsuba",
        "render() vs Mitsuba direct per emitter, 16 spp, filter, shadows",
        ">=",
        3.0,
    ),
    (
        "sweep_gain",
        "12-job sweep in one batch vs 12 single-job batches, net of start-up",
        ">=",
        4.0,
    ),
    (
        "process_render_vs_mitsuba_equal",
        "localillum render process vs Mitsuba direct per emitter process, 16 spp, net of 8x8",
        ">=",
        3.0,
    ),
    (
        "process_sweep_gain",
        "12-job sweep in one batch process vs 12 render processes (whole processes)",
        ">=",
        6.0,
    ),
    (
        "process_sweep_marginal",
        "sweep's marginal cost per job / a single job's net cost (whole processes)",
        "<=",
        0.4,
    ),
    ("render_over_rays_1spp", "render() / its primary + shadow rays alone, 1 spp", "<=", 1.3),
    ("render_over_rays_16spp", "render() / its primary + shadow rays alone, 16 spp", "<=", 1.15),
    ("loads_per_scene", "scene loads per scene and process, worst command", "<=", 1.0),
    (
        "small_frame_vs_direct4",
        "48x48 local frame (render(), read-back) / Mitsuba direct 4 spp, same scene, warm",
        "<=",
        1.0,
    ),
)


@dataclass(frozen=True)
class BenchConfig:
    """Sizes and repetitions of one benchmark mode."""

    mode: str
    runs: int
    kernel_size: tuple[int, int]
    kernel_lights: tuple[int, ...]
    #: the oracle is timed on at most this many pixel·lights (a strided pixel
    #: subset beyond, its time scaled by the pixel ratio: NumPy is linear in N)
    oracle_budget: int
    loop_lights: tuple[int, ...]
    frame_size: tuple[int, int]
    scaling_sizes: tuple[int, ...]
    scaling_lights: tuple[int, ...]
    compile_lights: tuple[int, ...]
    memory_size: tuple[int, int] | None
    cuda: bool = True
    #: warm runs of the full-frame section (cheap, and the noisiest numbers)
    frame_runs: int = 5
    #: spp ladder against Mitsuba: frame size, spp values, warm runs
    ladder_size: tuple[int, int] = (1024, 768)
    ladder_spp: tuple[int, ...] = (1, 4, 16, 64)
    ladder_runs: int = 3
    #: sweep gain: frame size and job count
    sweep_size: tuple[int, int] = (1024, 768)
    sweep_jobs: int = 12
    #: commands whose scene loads are counted (bench.pipeline.LOAD_COMMANDS)
    load_commands: tuple[str, ...] = ("render", "render --model auto", "validate", "demo", "batch")
    #: read-back / EXR write table: frame size
    exr_size: tuple[int, int] = (1024, 1024)
    #: whole processes (bench.process): film size, spp, interleaved runs of
    #: each command after one warm-up run (0 warm-ups in smoke), start-up probe size
    process_size: tuple[int, int] = (1024, 768)
    process_spp: int = 16
    process_runs: int = 3
    process_warmup: bool = True
    startup_size: tuple[int, int] = (1024, 768)
    #: render refused (or not) under a memory limit: size and limit [B]
    refusal_size: tuple[int, int] | None = (16384, 16384)
    refusal_limit: int = 8 << 30


BENCH_CONFIGS = {
    "full": BenchConfig(
        mode="full",
        runs=5,
        kernel_size=(1024, 1024),
        kernel_lights=(1, 8, 64, 512),
        oracle_budget=8 << 20,
        loop_lights=(1, 2, 4, 8, 16, 32, 64),
        frame_size=(1024, 1024),
        scaling_sizes=(256, 512, 1024, 2048),
        scaling_lights=(1, 8, 64, 512),
        compile_lights=(1, 2, 4, 8, 16, 32, 64, 128, 512),
        memory_size=(3840, 2160),
        frame_runs=9,
    ),
    "quick": BenchConfig(
        mode="quick",
        runs=5,
        kernel_size=(256, 256),
        kernel_lights=(1, 8, 64, 512),
        oracle_budget=1 << 20,
        loop_lights=(1, 4, 8, 16),
        frame_size=(256, 256),
        scaling_sizes=(128, 256, 512),
        scaling_lights=(1, 8, 64),
        compile_lights=(1, 8, 64, 512),
        memory_size=(3840, 2160),
        ladder_size=(256, 192),
        ladder_spp=(1, 4, 16),
        sweep_size=(256, 192),
        exr_size=(512, 512),
        process_size=(512, 384),
        process_runs=2,
        startup_size=(256, 192),
    ),
    # a few seconds: the schema test (tests/test_bench.py); numbers mean nothing
    "smoke": BenchConfig(
        mode="smoke",
        runs=1,
        kernel_size=(64, 64),
        kernel_lights=(1, 36),  # 36 mixed lights: groups of 9, 18, 9 (loops)
        oracle_budget=1 << 16,
        loop_lights=(1, 12),
        frame_size=(64, 64),
        scaling_sizes=(32, 64),
        scaling_lights=(1, 36),
        compile_lights=(1, 36),
        memory_size=(96, 54),
        cuda=False,
        frame_runs=1,
        ladder_size=(32, 24),
        ladder_spp=(1, 2),
        ladder_runs=1,
        sweep_size=(32, 24),
        sweep_jobs=2,
        load_commands=("render", "batch"),
        exr_size=(32, 32),
        refusal_size=(16384, 16384),
        process_size=(32, 24),
        process_spp=2,
        process_runs=1,
        process_warmup=False,
        startup_size=(32, 24),
    ),
}
