"""Mitsuba references: the ``direct`` integrator one emitter at a time.

``direct`` picks one emitter per sample at random (×N), so a multi-light
1-spp render is noise; with delta lights and ``emitter_samples > 1`` it is
biased (design.md §3). A reference therefore renders each emitter alone
with ``emitter_samples = bsdf_samples = 1`` and sums the images (light
transport is linear). With a box filter and pixel-centre rays (``spp = 1``)
and delta lights this is exactly the quantity the local model computes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mitsuba as mi
import numpy as np

from .gbuffer import make_sensor
from .scene.loader import LoadedScene, instantiate

__all__ = ["DirectRender", "render_direct"]


@dataclass
class DirectRender:
    """Sum over emitters of Mitsuba ``direct`` (H, W, 3), per-pixel variance of
    the mean (when ``moment`` was on), and per-emitter images."""

    image: np.ndarray
    variance: np.ndarray | None
    per_emitter: dict[str, np.ndarray]
    spp: int
    seed: int


def _integrator(moment: bool):
    direct = {"type": "direct", "hide_emitters": True, "emitter_samples": 1, "bsdf_samples": 1}
    return mi.load_dict({"type": "moment", "nested": direct} if moment else direct)


def render_direct(
    loaded: LoadedScene,
    spp: int = 1,
    seed: int = 0,
    *,
    moment: bool = False,
    emitters: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> DirectRender:
    """Render ``loaded`` with Mitsuba ``direct``, one emitter at a time, summed.

    ``spp = 1`` uses pixel-centre rays (stratified, no jitter); more samples
    use an independent sampler seeded with ``seed`` (each emitter gets its
    own seed offset so their noise is independent). With ``moment`` the
    variance of the per-pixel mean is returned too.
    """
    keys = emitters if emitters is not None else loaded.emitter_keys
    w, h = loaded.resolution
    total = np.zeros((h, w, 3), np.float64)
    var = np.zeros((h, w, 3), np.float64) if moment else None
    per = {}
    for j, key in enumerate(keys):
        scene = instantiate(loaded.source, loaded.source.with_only_emitter(key))
        sensor = make_sensor(loaded.sensor, loaded.resolution, spp, seed + 7919 * j, loaded.label)
        img = np.asarray(
            mi.render(
                scene, sensor=sensor, integrator=_integrator(moment), spp=spp, seed=seed + 7919 * j
            ),
            np.float64,
        )
        mean = img[..., :3]
        if moment:
            # moment AOVs: [mean (3), second moment (3)]; variance of the mean
            m2 = img[..., 3:6]
            var += np.maximum(m2 - mean * mean, 0.0) / spp
        per[key] = mean.astype(np.float32)
        total += mean
        if progress is not None:
            progress(key)
    return DirectRender(
        total.astype(np.float32), None if var is None else var.astype(np.float32), per, spp, seed
    )
