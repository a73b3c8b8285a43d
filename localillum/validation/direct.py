"""Mitsuba references: the ``direct`` integrator one emitter at a time.

``direct`` picks one emitter per sample at random (×N), so a multi-light
1-spp render is noise; with delta lights and ``emitter_samples > 1`` it is
biased (docs/design.md §3). A reference therefore renders each emitter alone
with ``emitter_samples = bsdf_samples = 1`` and sums the images (light
transport is linear). With a box filter and pixel-centre rays (``spp = 1``)
and delta lights this is exactly the quantity the local model computes.

Directly visible emitters (an area light's surface, the ``envmap`` or
``constant`` background) are in the references as in the scene's own
integrator: ``hide_emitters`` is the scene's (:attr:`LoadedScene.hide_emitters`,
Mitsuba's default False), as the local render's ``emission`` layer. Each
emitter's render carries its own visible radiance, so the per-emitter sum
has each exactly once; delta lights are never visible, so delta-light
references (and their exactness) do not change.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import mitsuba as mi
import numpy as np

from ..gbuffer import make_sensor
from ..scene.loader import EmitterScenes, LoadedScene
from ..variant import ensure_kernel_threads

__all__ = ["DirectRender", "render_direct", "render_direct_centres", "user_render", "ladder_spps"]


@dataclass
class DirectRender:
    """Sum over emitters of Mitsuba ``direct`` (H, W, 3), per-pixel variance of
    the mean (when ``moment`` was on), and per-emitter images."""

    image: np.ndarray
    variance: np.ndarray | None
    per_emitter: dict[str, np.ndarray]
    spp: int
    seed: int


def render_direct(
    loaded: LoadedScene,
    spp: int = 1,
    seed: int = 0,
    *,
    resolution: tuple[int, int] | None = None,
    emitters: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> DirectRender:
    """Render ``loaded`` with ``mi.render`` and ``direct``, one emitter at a time, summed.

    ``spp = 1`` uses pixel-centre rays (stratified, no jitter); more samples
    use an independent sampler seeded with ``seed`` (each emitter gets its
    own seed offset so their noise is independent). This is Mitsuba's own
    film path (box filter); for per-pixel variances use
    :func:`render_direct_centres`, which keeps the sample statistics per RGB
    channel (Mitsuba's ``moment`` integrator reports XYZ moments in RGB
    variants, so it cannot give per-channel variances).
    """
    ensure_kernel_threads()  # FTZ on every kernel, whatever the core count
    keys = emitters if emitters is not None else loaded.emitter_keys
    res = loaded.resolution(resolution)
    w, h = res
    total = np.zeros((h, w, 3), np.float64)
    per = {}
    scenes = EmitterScenes(loaded)  # one instantiation where it can
    for j, key in enumerate(keys):
        with scenes.calls():
            img = _direct_one(loaded, scenes.scene(key), res, spp, seed + 7919 * j)
        mean = np.asarray(img, np.float64)[..., :3]
        per[key] = mean.astype(np.float32)
        total += mean
        if progress is not None:
            progress(key)
    return DirectRender(total.astype(np.float32), None, per, spp, seed)


def _direct_one(loaded: LoadedScene, scene, res, spp: int, seed: int):
    """``mi.render`` of ``scene`` with ``direct`` through ``loaded``'s camera."""
    sensor = make_sensor(loaded.sensor, res, spp, seed, loaded.label)
    integrator = _direct(hide_emitters=loaded.hide_emitters)
    return mi.render(scene, sensor=sensor, integrator=integrator, spp=spp, seed=seed)


#: Largest wavefront (pixels × samples) traced in one pass.
MAX_LANES = 1 << 22


def _direct(emitter_samples: int = 1, hide_emitters: bool = True):
    return mi.load_dict(
        {
            "type": "direct",
            "hide_emitters": bool(hide_emitters),
            "emitter_samples": emitter_samples,
            "bsdf_samples": 1,
        }
    )


def pixel_centre_rays(loaded: LoadedScene, resolution: tuple[int, int]):
    """Primary rays through the pixel centres (as the local model's G-buffer)."""
    import drjit as dr

    w, h = resolution
    sensor = make_sensor(loaded.sensor, resolution, 1, 0, loaded.label)
    idx = dr.arange(mi.UInt32, w * h)
    y = idx // w
    x = idx - y * w
    pos = (mi.Point2f(mi.Float(x), mi.Float(y)) + 0.5) * mi.ScalarVector2f(1 / w, 1 / h)
    ray, _ = sensor.sample_ray_differential(
        mi.Float(sensor.shutter_open()), 0.0, pos, mi.Point2f(0.5)
    )
    return ray


def sample_direct(scene, rays, spp: int, seed: int, integrator=None, jitter=None):
    """Mitsuba ``direct`` estimates per pixel: the mean and the variance of
    that mean [(P, 3) float64 each].

    Each pixel gets ``spp`` independent samples (seeded ``independent``
    sampler), in passes of at most :data:`MAX_LANES` lanes. ``rays`` are the
    pixel-centre rays; with ``jitter(pix, sampler)`` every sample draws its
    own primary ray inside the pixel instead (a box-filtered film: each
    sample lands in exactly one pixel with weight 1).
    """
    ensure_kernel_threads()  # FTZ on every kernel, whatever the core count
    import drjit as dr

    integrator = integrator or _direct()
    P = dr.width(rays.o)
    per_pass = max(1, min(spp, MAX_LANES // max(P, 1)))
    s1 = np.zeros((P, 3))
    s2 = np.zeros((P, 3))
    done, k = 0, 0
    while done < spp:
        s = min(per_pass, spp - done)
        n = P * s
        pix = dr.arange(mi.UInt32, n) // s
        sampler = mi.load_dict({"type": "independent", "sample_count": s})
        sampler.seed(mi.UInt32((seed * 1_000_003 + k) % (1 << 32)), n)
        ray = dr.gather(type(rays), rays, pix) if jitter is None else jitter(pix, sampler)
        L, _, _ = integrator.sample(scene, sampler, ray)
        # float64 sums: L² overflows float32 from L ≈ 1.8e19 (a 1e30 [W/sr] light)
        L = dr.float64_array_t(type(L))(L)
        a = dr.block_sum(L, s)
        b = dr.block_sum(L * L, s)
        dr.eval(a, b)
        s1 += np.asarray(a.numpy(), np.float64).reshape(3, -1).T
        s2 += np.asarray(b.numpy(), np.float64).reshape(3, -1).T
        done += s
        k += 1
    mean = s1 / spp
    m2 = s2 / spp
    # E[L²] − E[L]² cancels: a difference within the sums' rounding error
    # (≤ 3·spp·ε·E[L²], Higham 2002 §4.2) is indistinguishable from 0 and is 0
    # (a delta light's identical samples: no variance however large L is)
    diff = m2 - mean * mean
    diff[diff <= 3.0 * spp * np.finfo(np.float64).eps * m2] = 0.0
    var_sample = diff * (spp / max(spp - 1, 1))
    return mean, var_sample / spp


#: largest finite float32, the EXR pixel type [same unit as the value]
FLOAT32_MAX = float(np.finfo(np.float32).max)


def _float32(loaded: LoadedScene, what: str, value: np.ndarray, emitter: str | None):
    """``value`` as float32, or bad input naming the scene, emitter and bound when
    it does not fit (an intensity of 1e30 [W/sr] has a variance of ~1e58)."""
    from ..errors import BadInputError

    peak = float(np.max(np.abs(value), initial=0.0))
    if np.isfinite(value).all() and peak <= FLOAT32_MAX:
        return value.astype(np.float32)
    scale = np.sqrt(peak / FLOAT32_MAX) if what == "variance" else peak / FLOAT32_MAX
    source = f"emitter {emitter!r}" if emitter else "its emitters"
    raise BadInputError(
        f"{loaded.label}: the Mitsuba reference's {what} reaches {peak:.3g} with "
        f"{source}, beyond float32's {FLOAT32_MAX:.3g}; scale the emitters' "
        f"intensities down by a factor of at least {scale:.3g}"
    )


def _jittered_rays(loaded: LoadedScene, resolution: tuple[int, int]):
    """``jitter(pix, sampler)``: a primary ray through a uniform point of each
    pixel and, for a sensor with an aperture (``thinlens``), a uniform point
    of the aperture, as Mitsuba's film renders it (depth of field; through the
    aperture's centre the box-filter reference of a thinlens scene was a
    pinhole's, every out-of-focus edge sharp)."""
    w, h = resolution
    sensor = make_sensor(loaded.sensor, resolution, 1, 0, loaded.label)
    aperture = bool(sensor.needs_aperture_sample())

    def jitter(pix, sampler):
        y = pix // w
        x = pix - y * w
        u = sampler.next_2d()
        pos = (mi.Point2f(mi.Float(x), mi.Float(y)) + u) * mi.ScalarVector2f(1 / w, 1 / h)
        lens = sampler.next_2d() if aperture else mi.Point2f(0.5)
        ray, _ = sensor.sample_ray_differential(mi.Float(sensor.shutter_open()), 0.0, pos, lens)
        return ray

    return jitter


def render_direct_centres(
    loaded: LoadedScene,
    spp: int = 1,
    seed: int = 0,
    *,
    resolution: tuple[int, int] | None = None,
    per_emitter: bool = True,
    emitters: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
    pixel_centres: bool = True,
) -> DirectRender:
    """Mitsuba ``direct`` with pixel-centre primary rays and ``spp`` light /
    BSDF samples per pixel.

    ``per_emitter=True`` is the reference (each emitter alone, summed; exact
    for delta lights at ``spp = 1``); ``False`` is Mitsuba's usual one-pass
    render with all emitters (one emitter picked at random per sample), used
    for the spp ladder. Pixel-centre rays keep geometric aliasing out of the
    comparison, so local and Mitsuba differ only in the lighting model;
    ``pixel_centres=False`` integrates over the pixel area instead (box filter).
    """
    res = loaded.resolution(resolution)
    w, h = res
    rays = pixel_centre_rays(loaded, res)
    jitter = None if pixel_centres else _jittered_rays(loaded, res)
    keys = (emitters if emitters is not None else loaded.emitter_keys) if per_emitter else [None]
    total = np.zeros((w * h, 3))
    var = np.zeros((w * h, 3))
    per = {}
    scenes = EmitterScenes(loaded)  # one instantiation where it can
    for j, key in enumerate(keys):
        scene = loaded.mi_scene if key is None else scenes.scene(key)
        integrator = _direct(hide_emitters=loaded.hide_emitters)
        with scenes.calls() if key is not None else contextlib.nullcontext():
            mean, v = sample_direct(scene, rays, spp, seed + 7919 * j, integrator, jitter=jitter)
        total += mean
        var += v
        if key is not None:
            per[key] = _float32(loaded, "image", mean.reshape(h, w, 3), key)
            _float32(loaded, "variance", v, key)
        if progress is not None:
            progress(str(key))
    return DirectRender(
        _float32(loaded, "image", total.reshape(h, w, 3), None),
        _float32(loaded, "variance", var.reshape(h, w, 3), None),
        per,
        spp,
        seed,
    )


# ----------------------------------------------------------------------------- the spp ladder


def user_render(loaded: LoadedScene, resolution: tuple[int, int], spp: int, seed: int = 0):
    """What a Mitsuba user runs for this scene at ``spp``: a function that calls
    ``mi.render`` of the loaded scene with ``direct`` (all emitters in one
    pass, one picked per sample; Mitsuba's film path), returning its image.

    The spp ladder of ``validate`` times this; its error is measured on
    :func:`render_direct_centres` with ``per_emitter=False`` at the same spp
    (the same estimator with pixel-centre primary rays, as the reference and
    the local model), because Mitsuba's film integrates over the pixel area
    and would add an antialiasing difference to its error that is not one.
    """
    sensor = make_sensor(loaded.sensor, resolution, spp, seed, loaded.label)
    integrator = _direct()
    scene = loaded.mi_scene

    def run():
        return mi.render(scene, sensor=sensor, integrator=integrator, spp=spp, seed=seed)

    return run


def ladder_spps(delta_only: bool, reference_spp: int, max_delta: int) -> list[int]:
    """Samples per pixel of Mitsuba's ladder: 1, 2, 4, … up to the reference's
    spp, or ``max_delta`` for delta-only scenes (whose reference needs 1)."""
    top = max_delta if delta_only else reference_spp
    out, spp = [], 1
    while spp <= top:
        out.append(spp)
        spp *= 2
    return out
