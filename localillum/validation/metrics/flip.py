"""HDR-ꟻLIP (flip-evaluator): a perceptual error map of HDR renders.

References
----------
- Andersson, P., Nilsson, J., Shirley, P., Akenine-Möller, T. (2021).
  Visualizing Errors in Rendered High Dynamic Range Images. *Eurographics
  2021 short papers* (HDR-ꟻLIP).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import flip_evaluator
import numpy as np

from ...errors import BadInputError
from .inputs import _FLOAT32_MAX, _luminance, _mask, _mean, _normalized, _pair, _positive

__all__ = ["flip_map", "flip_mean"]

# flip-evaluator aborts the whole process (not an exception) when its exposure range is
# empty, i.e. when the reference's maximum luminance is below its median floor (~1.2e-7).
# After division by the exposure scale a non-black reference has max Y >= 1.
_FLIP_SAFE_YMAX = 1e-6


_FLIP_KEYS = {"ppd", "vc", "startExposure", "stopExposure", "numExposures", "tonemapper"}
_FLIP_TONEMAPPERS = {"aces", "hable", "reinhard"}


def _flip_parameters(parameters: Mapping | None) -> dict:
    """Checked flip-evaluator settings: it exits the process on a bad one, so check here."""
    p = dict(parameters or {})
    unknown = set(p) - _FLIP_KEYS
    if unknown:
        raise BadInputError(f"unknown ꟻLIP parameters {sorted(unknown)}; use {sorted(_FLIP_KEYS)}")
    if "ppd" in p and "vc" in p:
        raise BadInputError("ꟻLIP parameters 'ppd' and 'vc' are mutually exclusive")
    if "ppd" in p:
        p["ppd"] = _positive(p["ppd"], "ꟻLIP parameter 'ppd'")
    if "vc" in p:
        p["vc"] = [_positive(v, "ꟻLIP parameter 'vc'") for v in p["vc"]]
        if len(p["vc"]) != 3:
            raise BadInputError("ꟻLIP parameter 'vc' needs 3 values (distance, pixels, width)")
    if "tonemapper" in p and str(p["tonemapper"]).lower() not in _FLIP_TONEMAPPERS:
        raise BadInputError(
            f"ꟻLIP tonemapper must be one of {sorted(_FLIP_TONEMAPPERS)}, got {p['tonemapper']!r}"
        )
    for k in ("startExposure", "stopExposure"):
        if k in p:
            p[k] = float(p[k])
            if not math.isfinite(p[k]):
                raise BadInputError(f"ꟻLIP parameter {k!r} must be finite, got {p[k]!r}")
    if {"startExposure", "stopExposure"} <= p.keys() and p["startExposure"] > p["stopExposure"]:
        raise BadInputError(
            f"ꟻLIP startExposure {p['startExposure']} exceeds stopExposure {p['stopExposure']}"
        )
    if "numExposures" in p:
        n = p["numExposures"]
        if isinstance(n, bool) or int(n) != n or n < 2:
            raise BadInputError(f"ꟻLIP numExposures must be an integer >= 2, got {n!r}")
        p["numExposures"] = int(n)
    return p


def _flip(reference: np.ndarray, test: np.ndarray, parameters: dict):
    error, _mean_error, used = flip_evaluator.evaluate(
        reference, test, "HDR", applyMagma=False, computeMeanError=False, parameters=parameters
    )
    return np.asarray(error, dtype=np.float64).reshape(reference.shape[:2]), used


def flip_map(img, ref, *, parameters: Mapping | None = None) -> np.ndarray:
    """Per-pixel HDR-ꟻLIP error of ``img`` against the reference ``ref``.

    Calls ``flip_evaluator.evaluate(ref, img, "HDR")`` (ACES tone mapper,
    67 pixels per degree, exposure range chosen by ꟻLIP from the reference:
    from log2(x_max / Y_max) to log2(x_max / Y_median)) on both images divided
    by the automatic common exposure scale of :func:`exposure_scale` and
    clipped to ≥ 0 (HDR-ꟻLIP needs non-negative input). Degenerate inputs
    flip-evaluator cannot take are handled here: identical (e.g. both black)
    → zeros; a black reference with a non-black test → the exposure range
    ꟻLIP chooses for the test image. The result is deterministic (ꟻLIP is a
    per-pixel filter pipeline; the mean is taken here in float64).

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)]; any size (8×8 and up
        is meaningful: the spatial filters span several pixels).
    parameters
        Optional flip-evaluator settings (``"ppd"`` or ``"vc"``,
        ``"startExposure"``, ``"stopExposure"``, ``"numExposures"``,
        ``"tonemapper"``) overriding its defaults, e.g. a fixed exposure range
        to bound the cost when more than half of the reference is black (ꟻLIP
        then evaluates ~24 exposures). Exposures refer to the scaled images.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float64 ꟻLIP error in [0, 1]; 0 for identical images.

    References
    ----------
    Andersson, Nilsson, Shirley, Akenine-Möller (2021), *Visualizing Errors
    in Rendered High Dynamic Range Images*, Eurographics short papers.
    """
    a, r = _pair(img, ref)
    params = _flip_parameters(parameters)
    a, r = _normalized(a, r, None)
    a32 = np.ascontiguousarray(np.minimum(a, _FLOAT32_MAX), dtype=np.float32)
    r32 = np.ascontiguousarray(np.minimum(r, _FLOAT32_MAX), dtype=np.float32)
    if np.array_equal(a32, r32):
        return np.zeros(r.shape[:2])
    explicit = {"startExposure", "stopExposure"} <= params.keys()
    if not explicit and _luminance(r32.astype(np.float64)).max() < _FLIP_SAFE_YMAX:
        # Black reference: ꟻLIP has no exposure range of its own; take the test image's
        # (its maximum luminance is >= 1 after the division by the exposure scale).
        _, used = _flip(a32, a32, params)
        params.update({k: used[k] for k in ("startExposure", "stopExposure", "numExposures")})
    d, _ = _flip(r32, a32, params)
    return np.where(np.isfinite(d), d, 0.0)


def flip_mean(img, ref, *, mask=None, parameters: Mapping | None = None) -> float:
    """Mean of :func:`flip_map` over the pixels in ``mask`` (default: all), in [0, 1]."""
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    return _mean(flip_map(a, r, parameters=parameters), m)
