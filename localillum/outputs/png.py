"""8-bit PNG previews and false-colour error maps.

PNGs are for people looking at results, never for measurement: the EXR
files (:mod:`localillum.outputs.exr`) hold the data. Both writers are
atomic, like the EXR writer (:func:`localillum.outputs.files.atomic_output`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from PIL import Image

from localillum.errors import BadInputError
from localillum.outputs.files import atomic_output

__all__ = [
    "colour_bar_png",
    "colour_bar_pixels",
    "error_png_with_bar",
    "encode_png",
    "false_colour",
    "false_colour_png",
    "preview_pixels",
    "srgb_oetf",
    "write_png_preview",
]

_SRGB_LINEAR_CUTOFF = 0.0031308
"""Linear value where the sRGB OETF switches from linear to power law."""


def srgb_oetf(x: np.ndarray | float) -> np.ndarray:
    r"""Encode linear sRGB values with the sRGB opto-electronic transfer function.

    .. math::

        V = \begin{cases}
            12.92\,L & L \le 0.0031308 \\
            1.055\,L^{1/2.4} - 0.055 & L > 0.0031308
        \end{cases}

    Parameters
    ----------
    x
        Linear relative values, 1 = reference white. Not clipped: values
        below 0 follow the linear segment, values above 1 the power law.

    Returns
    -------
    numpy.ndarray
        Non-linear encoded values ``V``, same shape; float inputs keep their
        dtype, others become float64. NaN stays NaN.

    References
    ----------
    IEC 61966-2-1:1999, Multimedia systems and equipment - Colour measurement
    and management - Part 2-1: Default RGB colour space - sRGB.

    Examples
    --------
    >>> srgb_oetf(np.array([0.0, 0.0031308, 0.5, 1.0])).round(6)
    array([0.      , 0.04045 , 0.735357, 1.      ])
    """
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    linear = x <= _SRGB_LINEAR_CUTOFF
    # Clamp the power-law branch's input so that x < 0 raises no warning.
    power = 1.055 * np.power(np.maximum(x, _SRGB_LINEAR_CUTOFF), 1.0 / 2.4) - 0.055
    return np.where(linear, 12.92 * x, power).astype(x.dtype, copy=False)


def _check_png_suffix(path: Path) -> None:
    if path.suffix.lower() != ".png":
        raise BadInputError(f"Cannot write {path}: the suffix {path.suffix!r} is not '.png'.")


def _save_png(path: Path, pixels: np.ndarray) -> Path:
    """Write an HxWx3 uint8 array atomically."""
    image = Image.fromarray(pixels)
    with atomic_output(path) as file:
        image.save(file, format="PNG")
    return path


def write_png_preview(
    path: str | os.PathLike[str],
    rgb_linear: np.ndarray,
    exposure: float = 0.0,
) -> Path:
    """Write a linear RGB image as an 8-bit sRGB PNG preview.

    Each value is scaled by ``2**exposure``, encoded with :func:`srgb_oetf`,
    clipped to [0, 1] and rounded to the nearest of 256 levels. NaN shows
    black, +inf white.

    Parameters
    ----------
    path
        Output path, ending in ``.png``; its directory must exist.
    rgb_linear
        HxWx3 linear sRGB values (e.g. radiance [W/(m²·sr)]), row 0 at the
        top.
    exposure
        Exposure adjustment [stops].

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    BadInputError
        If the suffix is not ``.png``, the directory is missing or not
        writable, the image is not HxWx3 or empty, or ``exposure`` is not
        finite.
    """
    path = Path(path)
    _check_png_suffix(path)
    return _save_png(path, preview_pixels(rgb_linear, exposure, what=f"Cannot write {path}: "))


def preview_pixels(rgb_linear: np.ndarray, exposure: float = 0.0, *, what: str = "") -> np.ndarray:
    """The HxWx3 uint8 sRGB pixels of :func:`write_png_preview` (same rules)."""
    rgb = np.asarray(rgb_linear, dtype=np.float64)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise BadInputError(f"{what}the image has shape {rgb.shape}, expected HxWx3.")
    if not math.isfinite(exposure):
        raise BadInputError(f"{what}the exposure {exposure!r} is not finite.")
    with np.errstate(over="ignore", invalid="ignore"):
        encoded = srgb_oetf(rgb * 2.0**exposure)
    encoded = np.clip(np.nan_to_num(encoded, nan=0.0, posinf=1.0, neginf=0.0), 0, 1)
    return np.rint(encoded * 255.0).astype(np.uint8)


def encode_png(pixels: np.ndarray) -> bytes:
    """PNG bytes of an HxWx3 (or HxW) uint8 array (for data URIs)."""
    import io

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels)).save(buf, format="PNG")
    return buf.getvalue()


def false_colour_png(
    path: str | os.PathLike[str],
    values: np.ndarray,
    vmin: float = 0.0,
    vmax: float | None = None,
    cmap: str = "magma",
) -> Path:
    """Write a scalar map (e.g. ΔE or FLIP error) as a false-colour PNG.

    Values are mapped linearly from [``vmin``, ``vmax``] onto the colour map
    and clipped at both ends; non-finite values (NaN, ±inf) are shown black.

    Parameters
    ----------
    path
        Output path, ending in ``.png``; its directory must exist.
    values
        HxW scalar values, row 0 at the top.
    vmin
        Value shown with the lowest colour.
    vmax
        Value shown with the highest colour; by default the largest finite
        value. If it is not above ``vmin``, every finite pixel gets the
        lowest colour.
    cmap
        Name of a Matplotlib colour map.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    BadInputError
        If the suffix is not ``.png``, the directory is missing or not
        writable, ``values`` is not HxW or empty, ``vmin``/``vmax`` is not
        finite, or ``cmap`` is not a Matplotlib colour map.
    """
    path = Path(path)
    _check_png_suffix(path)
    return _save_png(path, false_colour(values, vmin, vmax, cmap, what=f"Cannot write {path}: "))


def false_colour(
    values: np.ndarray,
    vmin: float = 0.0,
    vmax: float | None = None,
    cmap: str = "magma",
    *,
    what: str = "",
) -> np.ndarray:
    """The HxWx3 uint8 pixels of :func:`false_colour_png` (same rules)."""
    from matplotlib import colormaps  # deferred: slow to import

    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.size == 0:
        raise BadInputError(f"{what}the map has shape {values.shape}, expected HxW.")
    finite = np.isfinite(values)
    if vmax is None:
        vmax = float(values[finite].max()) if finite.any() else vmin
    for name, bound in (("vmin", vmin), ("vmax", vmax)):
        if not math.isfinite(bound):
            raise BadInputError(f"{what}{name} = {bound!r} is not finite.")
    try:
        colour_map = colormaps[cmap]
    except KeyError:
        raise BadInputError(f"{what}{cmap!r} is not a Matplotlib colour map.") from None

    span = vmax - vmin
    t = np.zeros_like(values)
    if span > 0:
        t[finite] = np.clip((values[finite] - vmin) / span, 0.0, 1.0)
    rgb = colour_map(t, bytes=True)[..., :3]
    rgb[~finite] = 0
    return np.ascontiguousarray(rgb)


def colour_bar_png(
    path: str | os.PathLike[str],
    vmin: float,
    vmax: float,
    label: str,
    cmap: str = "magma",
    *,
    width_px: int = 360,
) -> Path:
    """Write a horizontal colour bar from ``vmin`` to ``vmax`` with ticks and a
    ``label`` (the metric and its unit), matching :func:`false_colour_png`'s
    mapping (values beyond the ends are clipped to the end colours)."""
    path = Path(path)
    _check_png_suffix(path)
    return _save_png(path, colour_bar_pixels(vmin, vmax, label, cmap, width_px=width_px))


def colour_bar_pixels(
    vmin: float, vmax: float, label: str, cmap: str = "magma", *, width_px: int = 360
) -> np.ndarray:
    """The HxWx3 uint8 pixels of :func:`colour_bar_png`."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    dpi = 100
    fig = plt.figure(figsize=(width_px / dpi, 0.62), dpi=dpi)
    ax = fig.add_axes((0.04, 0.55, 0.92, 0.3))
    fig.colorbar(
        matplotlib.cm.ScalarMappable(norm=Normalize(vmin, vmax), cmap=cmap),
        cax=ax,
        orientation="horizontal",
    )
    ax.tick_params(labelsize=7, length=2, pad=1)
    ax.set_xlabel(label, fontsize=7, labelpad=1)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))


#: error map → (colour-bar maximum or None for the map's p99, its label):
#: ΔE2000 and ꟻLIP on the reports' fixed scales
ERROR_PNG_SCALES = {
    "delta_e": (10.0, "ΔE2000 (≈ 1 just noticeable, ≥ 10 obviously different)"),
    "flip": (1.0, "HDR-ꟻLIP (0 identical, 1 maximal)"),
    "abs_diff": (None, "|A − B| (mean over R, G, B), radiance units"),
}


def error_png_with_bar(
    path: str | os.PathLike[str], values: np.ndarray, kind: str, *, exposure: float = 0.0
) -> Path:
    """Write an (H, W) error map as a false-colour PNG (``magma``) with its
    colour bar under it, on :data:`ERROR_PNG_SCALES` (``abs_diff``: 0 to its
    99th percentile ÷ 2^``exposure``). Images narrower than 360 px are
    enlarged by an integer factor (nearest neighbour, pixels kept sharp)."""
    path = Path(path)
    _check_png_suffix(path)
    vmax, label = ERROR_PNG_SCALES[kind]
    values = np.asarray(values, np.float64)
    if vmax is None:
        finite = values[np.isfinite(values)]
        vmax = float(np.percentile(finite, 99.0)) / 2.0**exposure if finite.size else 1.0
        vmax = vmax if vmax > 0 else 1.0
    rgb = false_colour(values, 0.0, vmax, "magma", what=f"Cannot write {path}: ")
    k = max(1, math.ceil(360 / rgb.shape[1])) if rgb.shape[1] < 360 else 1
    rgb = np.repeat(np.repeat(rgb, k, axis=0), k, axis=1)
    title = f"{label}; colour bar 0–{vmax:.3g}"
    bar = colour_bar_pixels(0.0, vmax, title, width_px=max(rgb.shape[1], 360))
    width = max(rgb.shape[1], bar.shape[1])
    canvas = np.full((rgb.shape[0] + bar.shape[0], width, 3), 255, np.uint8)
    canvas[: rgb.shape[0], : rgb.shape[1]] = rgb
    canvas[rgb.shape[0] :, : bar.shape[1]] = bar
    return _save_png(path, canvas)
