"""CIEDE2000 colour difference of HDR renders (colour-science).

Both images are divided by one common exposure scale
(:func:`~localillum.validation.metrics.exposure_scale`), converted linear
sRGB → XYZ → CIELAB (D65) and compared per pixel with ΔE2000.

References
----------
- Sharma, G., Wu, W., Dalal, E. N. (2005). The CIEDE2000 color-difference
  formula: Implementation notes, supplementary test data, and mathematical
  observations. *Color Research & Application* 30(1), 21–30.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np

from .inputs import _mask, _mean, _normalized, _pair, _select

__all__ = ["delta_e2000_map", "delta_e2000_mean", "delta_e2000_p95"]


@functools.cache
def _colour():
    """``(colour, sRGB, D65)``: colour-science, imported on first use.

    ``import colour`` imports Matplotlib and SciPy (seconds), and every
    command's parser reads this package's metric names: importing it at the
    top would make ``localillum render`` pay for it (``localillum bench``,
    start-up section).

    sRGB has the RGB → XYZ matrix derived from its primaries and D65 white
    point, so linear (1, 1, 1) maps exactly to the D65 white used for CIELAB
    and neutral greys get a* = b* = 0 (the IEC 61966-2-1 4-decimal matrix
    misses D65 by ~1e-4).
    """
    with warnings.catch_warnings():
        # colour-science announces, once, that SciPy is missing; nothing used here needs it.
        warnings.filterwarnings("ignore", message=r'.*"SciPy" related API features.*')
        import colour
    srgb = colour.RGB_COLOURSPACES["sRGB"].copy()
    srgb.use_derived_matrix_RGB_to_XYZ = True
    return colour, srgb, np.asarray(srgb.whitepoint, dtype=np.float64)


# flip-evaluator aborts the whole process (not an exception) when its exposure range is
# empty, i.e. when the reference's maximum luminance is below its median floor (~1.2e-7).


def _lab(rgb: np.ndarray) -> np.ndarray:
    colour, srgb, d65 = _colour()
    xyz = colour.RGB_to_XYZ(
        rgb, srgb, illuminant=d65, chromatic_adaptation_transform=None, apply_cctf_decoding=False
    )
    return colour.XYZ_to_Lab(xyz, d65)


def delta_e2000_map(img, ref, *, white: float | None = None) -> np.ndarray:
    """Per-pixel CIEDE2000 colour difference of two HDR linear sRGB images.

    Both images are divided by the common exposure scale of
    :func:`exposure_scale` and clipped to ≥ 0, then converted linear sRGB →
    CIE XYZ (no decoding CCTF, D65, matrix derived from the sRGB primaries)
    → CIELAB (D65 white, Y = 1 ↦ L* = 100) with colour-science, and compared
    with ``colour.delta_E(..., method="CIE 2000")`` (k_L = k_C = k_H = 1).

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    white
        Radiance mapped to Y = 1; see :func:`exposure_scale`.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float64 ΔE2000 ≥ 0 (1 ≈ a just noticeable difference); 0
        for identical pixels. For neutral greys it is |ΔL*| / S_L, which
        equals the CIE76 |ΔL*| only where the mean L* is 50.

    References
    ----------
    Sharma, Wu, Dalal (2005), *The CIEDE2000 color-difference formula*,
    Color Res. Appl. 30(1).
    """
    a, r = _pair(img, ref)
    a, r = _normalized(a, r, white)
    colour = _colour()[0]
    d = np.asarray(colour.delta_E(_lab(a), _lab(r), method="CIE 2000"), dtype=np.float64)
    return np.where(np.isfinite(d), d, 0.0)


def delta_e2000_mean(img, ref, *, mask=None, white: float | None = None) -> float:
    """Mean of :func:`delta_e2000_map` over the pixels in ``mask`` (default: all)."""
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    return _mean(delta_e2000_map(a, r, white=white), m)


def delta_e2000_p95(img, ref, *, mask=None, white: float | None = None) -> float:
    """95th percentile (linear interpolation) of :func:`delta_e2000_map` over ``mask``."""
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    return float(np.percentile(_select(delta_e2000_map(a, r, white=white), m), 95.0))
