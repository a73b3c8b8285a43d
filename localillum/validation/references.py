"""Cached Mitsuba references (docs/design.md §8).

A reference is Mitsuba ``direct`` rendered one emitter at a time with
pixel-centre primary rays (:func:`localillum.reference.render_direct_centres`),
its per-pixel variance of the mean stored as an EXR layer. References are
cached on disk keyed by a hash of (the scene's identity — the content of
every file it reads and its defines, :meth:`LoadedScene.content_hash` —,
resolution, spp, seed, Mitsuba version and variant) in ``$LOCALILLUM_CACHE``
(default ``~/.cache/localillum``)/references. An entry is used only when it
carries its key and has the expected shape and finite values
(verified by :mod:`localillum.cache`: key, schema, shapes, finite values,
variance >= 0); anything else is rendered again and overwritten.

Read-ahead (:class:`ReferenceReadAhead`): ``validate`` starts reading the
cache files of the references it will need (the seed and the next one) in a
thread before it analyses the scene, so that the disk read overlaps that
work; the bytes are decoded and verified by :func:`get_reference` in the
calling thread, exactly as a plain read (OpenEXR prints a corrupt file's
messages on the process's stdout/stderr, which only the calling thread may
capture). Memory is bounded by the files asked for (two compressed entries,
each at most :data:`READ_AHEAD_MAX_BYTES`).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import mitsuba as mi
import numpy as np

from .. import cache
from ..scene.loader import LoadedScene
from .direct import render_direct_centres

__all__ = [
    "Reference",
    "ReferenceReadAhead",
    "cache_dir",
    "reference_key",
    "get_reference",
    "reference_attributes",
    "write_per_emitter",
    "PER_EMITTER_CACHE",
]


def cache_dir() -> Path:
    """Folder of cached references (:mod:`localillum.cache`; created on demand)."""
    return cache.root() / "references"


def reference_key(
    loaded: LoadedScene,
    spp: int,
    seed: int,
    pixel_centres: bool = True,
    resolution: tuple[int, int] | None = None,
) -> str:
    h = hashlib.sha256()
    h.update(loaded.content_hash().encode())
    h.update(
        json.dumps(
            [
                list(loaded.resolution(resolution)),
                int(spp),
                int(seed),
                mi.__version__,
                mi.variant(),
                # v3: the box-filter path samples a thinlens aperture
                "direct-centres-v1" if pixel_centres else "direct-film-box-v3",
                # visible emitters follow the scene's hide_emitters (was: always hidden)
                "hidden-emitters" if loaded.hide_emitters else "visible-emitters-v1",
            ]
        ).encode()
    )
    return h.hexdigest()[:32]


@dataclass
class Reference:
    image: np.ndarray  # (H, W, 3)
    variance: np.ndarray  # variance of the per-pixel mean
    spp: int
    seed: int
    time_s: float  # render time (0 when cached; see ``render_time_s``)
    render_time_s: float  # time it took to render when it was made
    cached: bool
    path: Path


#: the largest cache file a read-ahead holds in memory [B] (a larger one is
#: read from the file by :func:`get_reference`, as without read-ahead)
READ_AHEAD_MAX_BYTES = 256 << 20


def _read_bytes(path: Path) -> bytes | None:
    """The file's bytes, or None (absent, unreadable or over
    :data:`READ_AHEAD_MAX_BYTES`: the plain read handles and reports it)."""
    try:
        with path.open("rb") as f:
            if os.fstat(f.fileno()).st_size > READ_AHEAD_MAX_BYTES:
                return None
            return f.read()
    except OSError:
        return None


class ReferenceReadAhead:
    """The cache files of references, read in a thread while the caller works.

    ``ReferenceReadAhead(loaded, spp, seeds, resolution)`` starts reading the
    entry of each seed (in order, one thread); :func:`get_reference` with
    ``read_ahead=`` takes an entry's bytes (waiting for them if the read is
    not done) and decodes them as it would decode the file. Each entry is
    handed out once, then dropped: at most ``len(seeds)`` files are held.
    """

    def __init__(
        self,
        loaded: LoadedScene,
        spp: int,
        seeds,
        resolution: tuple[int, int] | None = None,
        pixel_centres: bool = True,
    ):
        keys = [reference_key(loaded, spp, s, pixel_centres, resolution) for s in seeds]
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="localillum-read-ahead")
        self._futures: dict[str, Future] = {
            k: pool.submit(_read_bytes, cache.entry_path("references", k, ".exr")) for k in keys
        }
        pool.shutdown(wait=False)  # the thread ends after the last read

    def take(self, key: str) -> bytes | None:
        """The bytes read for ``key`` (None: not asked for, absent or unreadable)."""
        future = self._futures.pop(key, None)
        return None if future is None else future.result()


def get_reference(
    loaded: LoadedScene,
    spp: int,
    seed: int = 0,
    *,
    resolution: tuple[int, int] | None = None,
    use_cache: bool = True,
    progress=None,
    pixel_centres: bool = True,
    read_ahead: ReferenceReadAhead | None = None,
) -> Reference:
    """The reference of ``loaded`` at ``spp`` and ``seed``, from the cache if present.

    ``pixel_centres=True`` (what ``validate`` compares with): every sample's
    primary ray goes through the pixel centre, so only the lighting is
    integrated. ``False``: Mitsuba's film with a box filter and random
    positions in the pixel (``moment``-wrapped), the pixel-area integral.
    ``read_ahead``: the cache file as a :class:`ReferenceReadAhead` read it
    (the same verification; a bad entry is rendered again and overwritten).
    """
    key = reference_key(loaded, spp, seed, pixel_centres, resolution)
    path = cache.entry_path("references", key, ".exr")
    w, h = loaded.resolution(resolution)
    shapes = {"beauty": (h, w, 3), "variance": (h, w, 3)}
    data = read_ahead.take(key) if read_ahead is not None and use_cache else None
    entry = cache.read_exr("references", key, shapes, data) if use_cache else None
    if entry is not None and not np.all(entry[0]["variance"] >= 0):
        entry = None  # a variance below 0 is no reference's: render again
    if entry is not None:
        layers, attrs = entry
        t = float(attrs.get("localillum.render_time_s", 0.0))
        return Reference(layers["beauty"], layers["variance"], spp, seed, 0.0, t, True, path)
    t0 = time.perf_counter()
    ref = render_direct_centres(
        loaded, spp, seed, resolution=resolution, progress=progress, pixel_centres=pixel_centres
    )
    t = time.perf_counter() - t0
    if pixel_centres and ref.per_emitter:  # the per-light breakdown reuses them
        per = [ref.per_emitter[k] for k in loaded.emitter_keys]
        loaded.caches.setdefault(PER_EMITTER_CACHE, {})[(spp, seed, resolution)] = per
    if use_cache:
        cache.write_exr(
            "references",
            key,
            {"beauty": ref.image, "variance": ref.variance},
            reference_attributes(loaded, spp, seed, resolution, pixel_centres, render_time_s=t),
        )
        if pixel_centres and ref.per_emitter:
            write_per_emitter(loaded, spp, seed, resolution, per)
    return Reference(ref.image, ref.variance, spp, seed, t, t, False, path)


#: ``loaded.caches`` key of the per-emitter reference images of this process
PER_EMITTER_CACHE = "per_emitter_reference"


def _per_emitter_key(loaded: LoadedScene, spp: int, seed: int, resolution=None) -> str:
    return f"{reference_key(loaded, spp, seed, True, resolution)}-per-emitter"


def read_per_emitter(loaded: LoadedScene, spp: int, seed: int, resolution=None):
    """The cached per-emitter images (verified by :mod:`localillum.cache`), or None."""
    w, h = loaded.resolution(resolution)
    names = [f"emitter{j}" for j in range(len(loaded.emitter_keys))]
    entry = cache.read_exr(
        "references",
        _per_emitter_key(loaded, spp, seed, resolution),
        {k: (h, w, 3) for k in names},
    )
    return None if entry is None else [entry[0][k] for k in names]


def write_per_emitter(loaded: LoadedScene, spp: int, seed: int, resolution, images) -> None:
    attrs = reference_attributes(loaded, spp, seed, resolution)
    attrs["localillum.emitter_keys"] = " ".join(loaded.emitter_keys)
    cache.write_exr(
        "references",
        _per_emitter_key(loaded, spp, seed, resolution),
        {f"emitter{j}": im for j, im in enumerate(images)},
        attrs,
    )


def reference_attributes(
    loaded: LoadedScene,
    spp: int,
    seed: int,
    resolution: tuple[int, int] | None = None,
    pixel_centres: bool = True,
    *,
    render_time_s: float | None = None,
) -> dict[str, object]:
    """EXR header attributes of a reference (typed, as a render's): what was
    rendered, how, and with which camera (``worldToCamera`` / ``worldToNDC``)."""
    import numpy as np

    from .. import __version__
    from ..gbuffer import camera_matrices

    w, h = loaded.resolution(resolution)
    a: dict[str, object] = {
        "localillum.version": __version__,
        "localillum.model": "mitsuba-direct",
        "localillum.integrator": "direct, one emitter at a time (emitter_samples=1, "
        f"bsdf_samples=1, hide_emitters={str(bool(loaded.hide_emitters)).lower()}), summed",
        "localillum.scene": loaded.label,
        "localillum.content_hash": loaded.content_hash(),
        "localillum.spp": int(spp),
        "localillum.seed": int(seed),
        "localillum.resolution": np.array([w, h], np.int32),
        "localillum.reference": "pixel-centres" if pixel_centres else "box-filter",
        "localillum.emitters": len(loaded.emitter_keys),
        "localillum.variant": mi.variant(),
        "mitsuba.version": mi.__version__,
    }
    if render_time_s is not None:
        a["localillum.render_time_s"] = float(render_time_s)
    a.update(camera_matrices(loaded.sensor, (w, h)))
    return a
