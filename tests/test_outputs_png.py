"""Tests for :mod:`localillum.outputs.png`."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from localillum.errors import BadInputError
from localillum.outputs.png import false_colour_png, srgb_oetf, write_png_preview

OETF_ATOL = 1e-7  # float64 evaluation vs. 7-digit reference values
OETF_ATOL_F32 = 1e-6  # float32 evaluation
CONTINUITY_ATOL = 1e-7  # the IEC branches meet to ~1e-8 at the cut-off

# (linear L, encoded V): IEC 61966-2-1 formula evaluated to 10 digits.
OETF_SPOT_VALUES = [
    (0.0, 0.0),  # black
    (0.0031308 / 2, 0.0202249680),  # linear segment: 12.92 * L
    (0.0031308, 0.0404499360),  # cut-off, 12.92 * 0.0031308 ≈ 0.04045
    (0.0031309, 0.0404511778),  # just above the cut-off: power law
    (0.18, 0.4613561295),  # 18 % mid grey
    (0.5, 0.7353569831),  # 1.055 * 0.5**(1/2.4) - 0.055
    (1.0, 1.0),  # reference white
    (2.0, 1.3532560461),  # above white: not clipped
    (-0.01, -0.1292),  # below black: linear segment, not clipped
]


@pytest.mark.parametrize(("linear", "encoded"), OETF_SPOT_VALUES)
def test_srgb_oetf_spot_values(linear: float, encoded: float) -> None:
    np.testing.assert_allclose(srgb_oetf(linear), encoded, rtol=0, atol=OETF_ATOL)


def test_srgb_oetf_is_continuous_and_monotonic() -> None:
    below = srgb_oetf(np.nextafter(0.0031308, 0.0))
    above = srgb_oetf(np.nextafter(0.0031308, 1.0))
    assert abs(above - below) < CONTINUITY_ATOL
    x = np.linspace(-0.1, 4.0, 10_001)
    assert (np.diff(srgb_oetf(x)) > 0).all()


def test_srgb_oetf_shapes_and_dtypes() -> None:
    x = np.random.default_rng(0).random((4, 3, 2, 3))
    assert srgb_oetf(x).shape == x.shape
    assert srgb_oetf(x.astype(np.float32)).dtype == np.float32
    np.testing.assert_allclose(
        srgb_oetf(x.astype(np.float32)), srgb_oetf(x), rtol=0, atol=OETF_ATOL_F32
    )
    assert srgb_oetf(np.array([0, 1])).dtype == np.float64  # ints become float64
    assert srgb_oetf(np.empty((0, 3))).shape == (0, 3)


def test_srgb_oetf_nonfinite() -> None:
    with np.errstate(all="raise"):  # no warnings for any input
        out = srgb_oetf(np.array([-np.inf, np.inf, np.nan]))
    assert out[0] == -np.inf
    assert out[1] == np.inf
    assert np.isnan(out[2])


# --- preview ----------------------------------------------------------------


def _read_png(path: Path) -> np.ndarray:
    with Image.open(path) as image:
        assert image.format == "PNG"
        assert image.mode == "RGB"
        return np.asarray(image)


def test_preview_size_and_values(tmp_path: Path) -> None:
    height, width = 3, 5
    rgb = np.zeros((height, width, 3))
    rgb[0, 0] = [1.0, 0.5, 0.0]  # white, mid, black channels
    rgb[1, 2] = [0.18, 2.0, -1.0]  # grey, over-exposed, negative
    rgb[2, 4] = [np.nan, np.inf, 0.0031308]  # NaN, +inf, cut-off

    path = write_png_preview(tmp_path / "preview.png", rgb)
    pixels = _read_png(path)

    assert pixels.shape == (height, width, 3)  # rows = height, row 0 on top
    assert pixels.dtype == np.uint8
    assert pixels[0, 0].tolist() == [255, 188, 0]  # round(255 * 0.73536) = 188
    assert pixels[1, 2].tolist() == [118, 255, 0]  # round(255 * 0.46136) = 118
    assert pixels[2, 4].tolist() == [0, 255, 10]  # round(255 * 0.04045) = 10
    expected = np.rint(np.clip(srgb_oetf(np.nan_to_num(rgb[1:2, :2])), 0, 1) * 255)
    np.testing.assert_array_equal(pixels[1:2, :2], expected)


def test_preview_exposure(tmp_path: Path) -> None:
    rgb = np.full((2, 2, 3), 0.25)
    darker = _read_png(write_png_preview(tmp_path / "a.png", rgb * 2, exposure=-1.0))
    same = _read_png(write_png_preview(tmp_path / "b.png", rgb))
    brighter = _read_png(write_png_preview(tmp_path / "c.png", rgb, exposure=2.0))

    np.testing.assert_array_equal(darker, same)  # 0.5 * 2**-1 = 0.25
    assert (brighter == 255).all()  # 0.25 * 2**2 = 1


def test_preview_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_png_preview(tmp_path / "preview.png", np.zeros((2, 2, 3)))
    before = path.read_bytes()

    def fail(*args: object) -> None:
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="simulated"):
        write_png_preview(path, np.ones((2, 2, 3)))
    with pytest.raises(OSError, match="simulated"):
        false_colour_png(tmp_path / "error.png", np.ones((2, 2)))

    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["preview.png"]


@pytest.mark.parametrize(
    ("name", "rgb", "exposure", "match"),
    [
        ("p.jpg", np.zeros((2, 2, 3)), 0.0, "'.jpg'"),
        ("p.png", np.zeros((2, 2)), 0.0, r"\(2, 2\)"),
        ("p.png", np.zeros((2, 2, 4)), 0.0, r"\(2, 2, 4\)"),
        ("p.png", np.zeros((0, 2, 3)), 0.0, r"\(0, 2, 3\)"),
        ("p.png", np.zeros((2, 2, 3)), float("nan"), "exposure"),
        ("missing/p.png", np.zeros((2, 2, 3)), 0.0, "does not exist"),
    ],
)
def test_preview_bad_input(
    tmp_path: Path, name: str, rgb: np.ndarray, exposure: float, match: str
) -> None:
    with pytest.raises(BadInputError, match=match) as info:
        write_png_preview(tmp_path / name, rgb, exposure)
    assert str(tmp_path / name) in str(info.value)


# --- false colour -----------------------------------------------------------


def test_false_colour_values(tmp_path: Path) -> None:
    from matplotlib import colormaps

    magma = colormaps["magma"]
    values = np.array([[0.0, 0.5, 1.0], [2.0, -1.0, np.nan]])

    path = false_colour_png(tmp_path / "error.png", values, vmin=0.0, vmax=1.0)
    pixels = _read_png(path)

    assert pixels.shape == (2, 3, 3)
    lowest, highest = magma(0.0, bytes=True)[:3], magma(1.0, bytes=True)[:3]
    assert pixels[0, 0].tolist() == list(lowest)  # vmin
    assert pixels[0, 1].tolist() == list(magma(0.5, bytes=True)[:3])  # middle
    assert pixels[0, 2].tolist() == list(highest)  # vmax
    assert pixels[1, 0].tolist() == list(highest)  # above vmax: clipped
    assert pixels[1, 1].tolist() == list(lowest)  # below vmin: clipped
    assert pixels[1, 2].tolist() == [0, 0, 0]  # NaN: black


def test_false_colour_default_vmax(tmp_path: Path) -> None:
    from matplotlib import colormaps

    values = np.array([[0.0, 4.0, np.inf]])  # inf is ignored for vmax, shown black
    pixels = _read_png(false_colour_png(tmp_path / "e.png", values, cmap="viridis"))
    assert pixels[0, 1].tolist() == list(colormaps["viridis"](1.0, bytes=True)[:3])
    assert pixels[0, 2].tolist() == [0, 0, 0]


def test_false_colour_constant_map(tmp_path: Path) -> None:
    pixels = _read_png(false_colour_png(tmp_path / "e.png", np.zeros((2, 2))))
    assert (pixels == pixels[0, 0]).all()  # no division by zero, one colour


@pytest.mark.parametrize(
    ("name", "values", "kwargs", "match"),
    [
        ("e.txt", np.zeros((2, 2)), {}, "'.txt'"),
        ("e.png", np.zeros((2, 2, 3)), {}, r"\(2, 2, 3\)"),
        ("e.png", np.zeros((0, 2)), {}, r"\(0, 2\)"),
        ("e.png", np.zeros((2, 2)), {"cmap": "no_such_map"}, "no_such_map"),
        ("e.png", np.zeros((2, 2)), {"vmax": float("inf")}, "vmax"),
    ],
)
def test_false_colour_bad_input(
    tmp_path: Path, name: str, values: np.ndarray, kwargs: dict, match: str
) -> None:
    with pytest.raises(BadInputError, match=match):
        false_colour_png(tmp_path / name, values, **kwargs)
    assert list(tmp_path.iterdir()) == []
