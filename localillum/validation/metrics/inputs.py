"""Shared input checks, luminance and the HDR exposure scale of the metrics.

See :mod:`localillum.validation.metrics` for the conventions (shapes,
dtypes, masks, the exposure scale of ΔE2000 and ꟻLIP).
"""

from __future__ import annotations

import math

import numpy as np

from ...errors import BadInputError

#: Percentile of the reference luminance mapped to Y = 1 (L* = 100) for ΔE and ꟻLIP.
EXPOSURE_PERCENTILE = 99.0
#: Luminance Y of linear sRGB (Rec. 709 primaries, D65): the Y row of the sRGB matrix.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _image(x, name: str) -> np.ndarray:
    """``x`` as a finite float64 ``(H, W, 3)`` array, else a BadInputError naming ``name``."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise BadInputError(f"{name} is not a numeric array: {e}") from None
    if a.ndim != 3 or a.shape[-1] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise BadInputError(f"{name} must be an (H, W, 3) linear RGB image, got shape {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise BadInputError(
            f"{name} contains {int(bad.sum())} non-finite values (NaN or Inf); "
            "metrics need finite linear RGB"
        )
    return a


def _pair(img, ref) -> tuple[np.ndarray, np.ndarray]:
    a, r = _image(img, "img"), _image(ref, "ref")
    if a.shape != r.shape:
        raise BadInputError(f"img has shape {a.shape} but ref has shape {r.shape}")
    return a, r


def _mask(mask, shape: tuple[int, ...]) -> np.ndarray | None:
    """``mask`` as a boolean ``(H, W)`` array selecting at least one pixel (None: all)."""
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise BadInputError(f"mask must be a boolean array, got dtype {m.dtype}")
    if m.shape != tuple(shape[:2]):
        raise BadInputError(f"mask must have shape {tuple(shape[:2])}, got {m.shape}")
    if not m.any():
        raise BadInputError("mask selects no pixel")
    return m


def _positive(x, name: str) -> float:
    if isinstance(x, bool):
        raise BadInputError(f"{name} must be a positive number, got {x!r}")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise BadInputError(f"{name} must be a positive number, got {x!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise BadInputError(f"{name} must be a positive finite number, got {x!r}")
    return v


def _select(values: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Per-pixel values (``(H, W)`` or ``(H, W, C)``) of the pixels in ``mask``."""
    return values if mask is None else values[mask]


def _mean(values: np.ndarray, mask: np.ndarray | None) -> float:
    return float(np.mean(_select(values, mask)))


def _luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb @ np.asarray(LUMINANCE_WEIGHTS)


def exposure_scale(img, ref, *, white: float | None = None) -> float:
    """The common scale ``s`` both images are divided by before ΔE2000 and ꟻLIP.

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    white
        Radiance [W/(m²·sr)] mapped to luminance Y = 1 (CIELAB L* = 100). If
        None: the reference's 99th-percentile luminance (negative values
        clipped to 0), falling back to its maximum, then to the same
        statistics of ``img``, then to 1 when both images are black.

    Returns
    -------
    float
        ``s`` > 0.
    """
    if white is not None:
        return _positive(white, "white")
    a, r = _pair(img, ref)
    for x in (r, a):
        y = _luminance(np.maximum(x, 0.0))
        for s in (float(np.percentile(y, EXPOSURE_PERCENTILE)), float(y.max())):
            if s > 0.0:
                return s
    return 1.0


def _normalized(a: np.ndarray, r: np.ndarray, white: float | None):
    s = exposure_scale(a, r, white=white)
    return np.maximum(a / s, 0.0), np.maximum(r / s, 0.0)
