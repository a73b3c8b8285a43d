"""Tiles and sample batches: a frame as a sequence of short kernel launches
under a memory budget.

A frame of P pixels at S samples per pixel is rendered as **pixel tiles**
(row-major pixel ranges ``[start, start + lanes)``, one lane per pixel) and,
within a tile, **sample batches** (samples ``[s0, s1)`` of every pixel of the
tile, the loop state carried from one launch to the next). Both are exact:

- a pixel's random numbers are a ``PCG32`` seeded by ``(seed, pixel index)``
  (:func:`localillum.renderer.occlusion.lane_rng`) and its samples are summed in
  sample order, so neither depends on the tile a pixel falls in;
- a sample batch resumes the summation where the previous one stopped (the
  running sums and the generator's state are the loop state), so batches do
  not change the order of the additions.

A tiled render is therefore bit-identical to the same render in one launch
(tests/test_renderer_tiles.py). Tiles also keep every launch short (about
:data:`TARGET_LAUNCH_S`, so Ctrl-C is handled between launches) and lift the
2³² lane limit of one launch: lanes are pixels of a tile, never pixels × spp.

Memory: the full-resolution layers live in NumPy (``output_bytes``: every
channel, float32); a launch needs ``lane_bytes`` per lane on top (Dr.Jit's
outputs, the loop state in and out, and a shared G-buffer when one is
reused). The budget is ``--max-memory`` or :data:`DEFAULT_FRACTION` of the
memory available to the process (the least of ``MemAvailable``, the cgroup's
limit minus its usage and ``RLIMIT_AS`` minus the address space in use). A
frame whose layers alone do not fit, or whose smallest tile does not, is
refused before anything is rendered (:class:`MemoryBudgetError`, bad input,
exit status 2) with the estimate.
"""

from __future__ import annotations

import functools
import re
import resource
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import BadInputError
from ..outputs.files import format_bytes

__all__ = [
    "DEFAULT_FRACTION",
    "TARGET_LAUNCH_S",
    "MIN_LANES",
    "MIN_LAUNCH_LANE_SAMPLES",
    "MAX_PIXELS",
    "SAMPLE_BLOCK",
    "LaunchLimits",
    "MemoryBudgetError",
    "FramePlan",
    "Schedule",
    "available_memory",
    "memory_budget",
    "set_memory_limit",
    "parse_memory",
    "plan_frame",
]

#: share of the available memory a render may use by default
DEFAULT_FRACTION = 0.8
#: wall time a launch aims at [s] (Ctrl-C is handled between launches). Each
#: launch traces its kernel again in Python (≈ 40 ms for a 16-spp frame with 4
#: shadowed lights, 1024×768, 2 cores): at 0.5 s that frame took 4 launches
#: and render() was 1.22× its own rays, in one launch 1.11×
TARGET_LAUNCH_S = 1.0
#: lane-samples of the first launch of a frame (before any launch was timed),
#: divided by the configuration's cost hint (≈ 0.8 s on an idle 2-core machine
#: with 4 lights and shadows)
INITIAL_LANE_SAMPLES = 1 << 23
#: fewest lane-samples of a timed launch: a launch also costs Python tracing
#: (tens of ms), so on a loaded machine launches grow rather than multiply
#: (about 0.3 s on an idle 2-core machine with 4 lights and shadows)
MIN_LAUNCH_LANE_SAMPLES = 1 << 21
#: smallest pixel tile (smaller tiles waste launches; a frame that cannot
#: afford this many lanes is refused)
MIN_LANES = 1 << 12
#: pixel indices are UInt32 lanes
MAX_PIXELS = (1 << 32) - 1
#: samples summed in float32 before the running sum goes to float64
#: (spp > SAMPLE_BLOCK only; float32 alone stops growing after 2^24 terms)
SAMPLE_BLOCK = 4096
#: allocator slack on the per-lane estimate (Dr.Jit caches freed blocks)
_SLACK = 1.5


class MemoryBudgetError(BadInputError):
    """A frame does not fit the memory budget even in the smallest tiles."""


@dataclass(frozen=True)
class LaunchLimits:
    """Caps on one kernel launch (tests and benchmarks; ``None``: no cap).

    ``lanes``: pixels per tile; ``samples``: samples per pixel per launch;
    ``seconds``: the time a launch aims at (``None``: no time-based split).
    """

    lanes: int | None = None
    samples: int | None = None
    seconds: float | None = TARGET_LAUNCH_S

    @classmethod
    def one_launch(cls) -> LaunchLimits:
        """A frame in as few launches as the memory budget allows."""
        return cls(None, None, None)


_LIMIT: dict[str, int] = {}


def set_memory_limit(limit: int | None) -> None:
    """Set (``None``: clear) this process's default render memory budget [B]
    (the CLI's ``--max-memory``)."""
    if limit is None:
        _LIMIT.pop("bytes", None)
    else:
        _LIMIT["bytes"] = int(limit)


#: size suffixes: binary (K, M, G, T and KiB …) and decimal (KB, MB, GB, TB)
_UNITS = {"": 1, "b": 1}
for _i, _p in enumerate("kmgt", 1):
    _UNITS[_p] = _UNITS[_p + "ib"] = 1 << (10 * _i)
    _UNITS[_p + "b"] = 10 ** (3 * _i)


def parse_memory(text: str, name: str = "--max-memory") -> int:
    """Bytes of a size such as ``8G`` / ``8GiB`` (2³⁰ B), ``8GB`` (10⁹ B),
    ``512M`` or a plain byte count; at least 1 MiB."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([a-zA-Z]*)\s*", str(text))
    scale = _UNITS.get(m.group(2).lower()) if m else None
    if m is None or scale is None:
        raise BadInputError(f"{name} {text!r}: expected a size such as 8G, 512M or 8GB")
    value = float(m.group(1)) * scale
    if value < 1 << 20:
        raise BadInputError(f"{name} {text!r}: must be at least 1M")
    return int(value)


def _kib_field(path: str, key: str) -> int | None:
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


@functools.cache
def _cgroup_files() -> tuple[tuple[Path, Path], ...]:
    """(limit, usage) files of this process's memory cgroups (v2, v1), in
    /proc/self/cgroup's order: a process stays in its cgroup, so this is read
    once (the files' values are read at every call of :func:`_cgroup_free`)."""
    try:
        lines = Path("/proc/self/cgroup").read_text().splitlines()
    except OSError:
        return ()
    out = []
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        rel = parts[2].lstrip("/")
        if parts[1] == "":  # v2
            d = Path("/sys/fs/cgroup") / rel
            out.append((d / "memory.max", d / "memory.current"))
        elif "memory" in parts[1].split(","):
            d = Path("/sys/fs/cgroup/memory") / rel
            out.append((d / "memory.limit_in_bytes", d / "memory.usage_in_bytes"))
    return tuple(out)


def _cgroup_free() -> int | None:
    """Limit minus usage of this process's cgroup (v2, else v1), if limited."""
    for limit_file, used_file in _cgroup_files():
        limit, used = _read_int(limit_file), _read_int(used_file)
        if limit is not None and used is not None and limit < 1 << 60:
            return max(limit - used, 0)
    return None


#: how long :func:`available_memory`'s answer is reused [s]: reading
#: /proc/meminfo takes ~0.5 ms, and a batch of small frames asked 3 times a
#: job (1200 reads, 0.9 s of a 400-job batch of 8x8 frames)
AVAILABLE_MEMORY_TTL_S = 0.25
_AVAILABLE: dict[str, tuple[float, tuple[int, str]]] = {}


def available_memory() -> tuple[int, str]:
    """Bytes this process can still allocate, and where the bound comes from
    (read again after :data:`AVAILABLE_MEMORY_TTL_S`)."""
    now = time.monotonic()
    last = _AVAILABLE.get("last")
    if last is not None and 0 <= now - last[0] < AVAILABLE_MEMORY_TTL_S:
        return last[1]
    answer = _available_memory()
    _AVAILABLE["last"] = (now, answer)
    return answer


def _available_memory() -> tuple[int, str]:
    found: list[tuple[int, str]] = []
    avail = _kib_field("/proc/meminfo", "MemAvailable:")
    if avail is not None:
        found.append((avail, "MemAvailable"))
    cg = _cgroup_free()
    if cg is not None:
        found.append((cg, "cgroup memory limit"))
    for rlim, label, field in (
        (resource.RLIMIT_AS, "ulimit -v", "VmSize:"),
        (resource.RLIMIT_DATA, "ulimit -d", "VmData:"),
    ):
        soft, _ = resource.getrlimit(rlim)
        if soft != resource.RLIM_INFINITY:
            used = _kib_field("/proc/self/status", field) or 0
            found.append((max(soft - used, 0), label))
    if not found:
        return 8 << 30, "assumed (no /proc/meminfo)"
    return min(found)


def memory_budget(max_memory: int | None = None) -> tuple[int, str]:
    """The render budget [B] and its source: ``max_memory``, else the process
    default (:func:`set_memory_limit`), else :data:`DEFAULT_FRACTION` of
    :func:`available_memory`."""
    if max_memory is not None:
        return int(max_memory), "--max-memory"
    if "bytes" in _LIMIT:
        return _LIMIT["bytes"], "--max-memory"
    avail, source = available_memory()
    return int(avail * DEFAULT_FRACTION), f"{DEFAULT_FRACTION:.0%} of available memory ({source})"


@dataclass(frozen=True)
class FramePlan:
    """Memory plan of one frame: what its layers and a launch's lanes cost.

    ``channels``: float32 channels of the frame's layers in NumPy (every layer,
    beauty included); ``lane_bytes``: Dr.Jit memory per lane of a launch;
    ``shared_bytes``: memory held for the whole frame besides the layers (a
    traced G-buffer reused by several configurations).
    """

    width: int
    height: int
    spp: int
    channels: int
    exr_channels: int
    lane_bytes: int
    shared_bytes: int
    budget: int
    budget_source: str

    @property
    def pixels(self) -> int:
        return self.width * self.height

    @property
    def output_bytes(self) -> int:
        """The frame's layers in NumPy [B] (float32)."""
        return self.pixels * self.channels * 4

    @property
    def exr_bytes(self) -> int:
        """Uncompressed size of the frame's EXR [B] (channels plus the line
        offset table; the header is small)."""
        return self.pixels * self.exr_channels * 4 + 8 * (self.height // 16 + 1) + 65536

    @property
    def max_lanes(self) -> int:
        """Lanes per launch the budget allows (may be < MIN_LANES: refused)."""
        room = self.budget - self.output_bytes - self.shared_bytes
        return max(int(room // max(self.lane_bytes, 1)), 0)

    def peak_bytes(self, lanes: int) -> int:
        """Estimated memory of the frame with launches of ``lanes`` [B]."""
        return self.output_bytes + self.shared_bytes + lanes * self.lane_bytes

    def check(self, label: str = "render") -> None:
        """Raise :class:`MemoryBudgetError` when even the smallest tile does not fit."""
        lanes = min(self.pixels, MIN_LANES)
        if self.peak_bytes(lanes) <= self.budget:
            return
        need = self.peak_bytes(lanes)
        shared = f", {format_bytes(self.shared_bytes)} shared" if self.shared_bytes else ""
        raise MemoryBudgetError(
            f"{label}: {self.width}x{self.height} at {self.spp} spp needs at least "
            f"{format_bytes(need)} ({format_bytes(self.output_bytes)} for {self.channels} "
            f"float32 channels of {self.pixels} pixels{shared}, {lanes} lanes x "
            f"{self.lane_bytes} B per tile) but the memory budget is "
            f"{format_bytes(self.budget)} ({self.budget_source}); lower --resolution or raise "
            "--max-memory"
        )


def plan_frame(
    width: int,
    height: int,
    spp: int,
    channels: int,
    exr_channels: int,
    lane_bytes: int,
    shared_bytes: int = 0,
    max_memory: int | None = None,
) -> FramePlan:
    """The :class:`FramePlan` of a frame (see :class:`FramePlan` for the terms)."""
    if width * height > MAX_PIXELS:
        raise BadInputError(
            f"--resolution {width}x{height}: {width * height} pixels exceed 2^32 - 1"
        )
    budget, source = memory_budget(max_memory)
    return FramePlan(
        int(width),
        int(height),
        int(spp),
        int(channels),
        int(exr_channels),
        int(lane_bytes * _SLACK),
        int(shared_bytes),
        budget,
        source,
    )


class Schedule:
    """Pixel tiles and sample batches of one frame (see module docs).

    Launch sizes are in lane-samples (lanes × samples per launch): the first
    is ``INITIAL_LANE_SAMPLES / cost``, later ones follow the measured rate so
    that a launch takes about ``limits.seconds``. A tile takes every sample of
    its pixels when that fits (no loop state to carry), else sample batches.
    Tiles are a power of two of lanes (except the last, which takes in a rest
    of at most half a tile rather than leave it a launch of its own), so Dr.Jit's
    allocator reuses its blocks. The split never changes the result (module docs).
    """

    def __init__(self, plan: FramePlan, limits: LaunchLimits | None = None, cost: float = 1.0):
        self.plan = plan
        self.limits = limits or LaunchLimits()
        self.cost = max(float(cost), 1e-3)
        self.target = max(INITIAL_LANE_SAMPLES / self.cost, MIN_LAUNCH_LANE_SAMPLES)
        cap = plan.max_lanes
        if self.limits.lanes is not None:
            cap = min(cap, self.limits.lanes)
        self.max_lanes = max(1, min(cap, plan.pixels))
        self.launches = 0
        self.tile_sizes: list[int] = []
        self._joined = False  # the current tile took in the rest of the frame

    def _timed(self) -> bool:
        return self.limits.seconds is not None

    def tiles(self):
        """Yield ``(start, lanes)`` pixel ranges covering the frame in order."""
        p, spp = self.plan.pixels, self.plan.spp
        start = 0
        while start < p:
            lanes = self.max_lanes
            if self._timed():
                want = max(int(self.target // spp), MIN_LANES)
                lanes = min(lanes, 1 << max(want.bit_length() - 1, 0))
            lanes = max(1, min(lanes, p - start))
            rest = p - start - lanes
            self._joined = 0 < rest <= lanes // 2 and p - start <= self.max_lanes
            if self._joined:
                lanes = p - start  # a last tile of at most half a tile joins this one
            self.tile_sizes.append(lanes)
            yield start, lanes
            start += lanes

    def batches(self, lanes: int):
        """Yield ``(s0, s1)`` sample ranges of a tile of ``lanes`` pixels."""
        spp = self.plan.spp
        s0 = 0
        while s0 < spp:
            n = spp - s0
            if self.limits.samples is not None:
                n = min(n, self.limits.samples)
            if self._timed():  # (a joined tile may take 1.5 launches' worth)
                target = self.target * (1.5 if self._joined else 1.0)
                n = min(n, max(int(target // lanes), 1))
            yield s0, s0 + n
            s0 += n

    def timed(self, lane_samples: int, seconds: float) -> None:
        """Record a launch: the next launches aim at ``limits.seconds``."""
        self.launches += 1
        if self._timed() and seconds > 0:
            rate = lane_samples / seconds
            want = rate * self.limits.seconds
            target = min(max(want, self.target / 4), self.target * 4)
            self.target = max(target, MIN_LAUNCH_LANE_SAMPLES)

    def summary(self) -> dict:
        """Tiles, launches and the plan's numbers (``RenderOutput.tiling``)."""
        sizes = self.tile_sizes
        return {
            "tiles": len(sizes),
            "tile_lanes": max(sizes) if sizes else 0,
            "launches": self.launches,
            "budget_bytes": self.plan.budget,
            "budget_source": self.plan.budget_source,
            "estimated_peak_bytes": self.plan.peak_bytes(max(sizes) if sizes else 0),
        }
