"""Tests for :mod:`localillum.outputs.exr` (design §6)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from localillum.errors import BadInputError
from localillum.outputs import exr
from localillum.outputs.exr import (
    LAYER_CHANNELS,
    channel_names,
    is_complete_exr,
    read_exr,
    write_exr,
)

HEIGHT, WIDTH = 5, 7  # non-square, so that a transposition would show

ATTRIBUTES = {
    "localillum.version": "0.1.0",
    "localillum.model": "blinn-phong",
    "localillum.normalization": "energy",
    "localillum.shading": "smooth",
    "localillum.shadows": "on",
    "localillum.spp": "16",
    "localillum.scene": "scenes/cornell.json",
    "mitsuba.version": "3.6.0",
}

CONTRACT_CHANNELS = sorted(
    [
        *("R", "G", "B"),  # beauty, top level
        *("ambient.R", "ambient.G", "ambient.B"),
        *("diffuse.R", "diffuse.G", "diffuse.B"),
        *("specular.R", "specular.G", "specular.B"),
        *("albedo.R", "albedo.G", "albedo.B"),
        *("position.X", "position.Y", "position.Z"),
        *("normal.X", "normal.Y", "normal.Z"),
        "depth.Z",
        "delta_e.Y",  # extra one-channel layer
        *("variance.R", "variance.G", "variance.B"),  # extra three-channel layer
    ]
)


def _layers(seed: int = 0) -> dict[str, np.ndarray]:
    """Every contract layer plus two extra ones, seeded random float32."""
    rng = np.random.default_rng(seed)

    def rgb() -> np.ndarray:
        return rng.standard_normal((HEIGHT, WIDTH, 3)).astype(np.float32)

    layers = {name: rgb() for name in ("ambient", "diffuse", "specular", "albedo")}
    layers["beauty"] = layers["ambient"] + layers["diffuse"] + layers["specular"]
    layers["position"] = rgb()
    layers["normal"] = rgb()
    layers["depth"] = rng.random((HEIGHT, WIDTH)).astype(np.float32)
    layers["delta_e"] = rng.random((HEIGHT, WIDTH, 1)).astype(np.float32)
    layers["variance"] = rgb()
    return layers


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if exr.TEMPORARY_NAME.match(p.name))


# --- channel naming ---------------------------------------------------------


@pytest.mark.parametrize(
    ("layer", "n_channels", "expected"),
    [
        ("beauty", 3, ("R", "G", "B")),  # top level, no prefix
        ("diffuse", 3, ("diffuse.R", "diffuse.G", "diffuse.B")),
        ("normal", 3, ("normal.X", "normal.Y", "normal.Z")),
        ("depth", 1, ("depth.Z",)),  # the one .Z-only layer
        ("flip", 1, ("flip.Y",)),  # unknown scalar layer
        ("variance", 3, ("variance.R", "variance.G", "variance.B")),  # unknown RGB
    ],
)
def test_channel_names(layer: str, n_channels: int, expected: tuple[str, ...]) -> None:
    assert channel_names(layer, n_channels) == expected


@pytest.mark.parametrize(("layer", "n_channels"), [("depth", 3), ("beauty", 1), ("x", 2)])
def test_channel_names_bad_count(layer: str, n_channels: int) -> None:
    with pytest.raises(BadInputError, match=layer):
        channel_names(layer, n_channels)


def test_layer_channels_cover_contract() -> None:
    assert set(LAYER_CHANNELS) == {
        "beauty",
        "ambient",
        "diffuse",
        "specular",
        "emission",  # second round: directly visible emitters and the background
        "albedo",
        "position",
        "normal",
        "depth",
    }


# --- round trip and file format ---------------------------------------------


def test_round_trip_bit_exact(tmp_path: Path) -> None:
    layers = _layers()
    path = write_exr(tmp_path / "render.exr", layers, ATTRIBUTES)
    assert path == tmp_path / "render.exr"

    read, attributes = read_exr(path)

    assert set(read) == set(layers)
    for name, expected in layers.items():
        expected = expected.reshape(HEIGHT, WIDTH) if expected.shape[-1:] == (1,) else expected
        assert read[name].dtype == np.float32
        # Bit-exact: float32 in, float32 stored, float32 out.
        np.testing.assert_array_equal(read[name], expected, strict=True)
    for key, value in ATTRIBUTES.items():
        assert attributes[key] == value


def test_float64_input_is_stored_as_float32(tmp_path: Path) -> None:
    beauty = np.random.default_rng(1).random((HEIGHT, WIDTH, 3))
    read, _ = read_exr(write_exr(tmp_path / "f64.exr", {"beauty": beauty}))
    np.testing.assert_array_equal(read["beauty"], beauty.astype(np.float32))


def test_file_format_matches_contract(tmp_path: Path) -> None:
    path = write_exr(tmp_path / "render.exr", _layers(), ATTRIBUTES)

    image = OpenEXR.File(str(path), separate_channels=True)
    header, channels, n_parts = image.header(), image.channels(), len(image.parts)

    assert n_parts == 1
    assert sorted(channels) == CONTRACT_CHANNELS
    assert all(c.type() == OpenEXR.FLOAT for c in channels.values())
    assert header["compression"] == OpenEXR.ZIP_COMPRESSION
    assert header["type"] == OpenEXR.scanlineimage
    assert header["lineOrder"] == OpenEXR.INCREASING_Y
    data_min, data_max = header["dataWindow"]
    assert data_min.tolist() == [0, 0]
    assert data_max.tolist() == [WIDTH - 1, HEIGHT - 1]
    for key, value in ATTRIBUTES.items():
        assert header[key] == value


def test_row_zero_is_top(tmp_path: Path) -> None:
    # Vertical ramp: row index stored as value, so the top row is 0 and the
    # bottom row HEIGHT - 1; a horizontal ramp checks the columns.
    rows = np.arange(HEIGHT, dtype=np.float32)[:, None]
    cols = np.arange(WIDTH, dtype=np.float32)[None, :]
    ramp = np.broadcast_to(rows * 100 + cols, (HEIGHT, WIDTH))
    path = write_exr(tmp_path / "ramp.exr", {"beauty": np.stack([ramp] * 3, -1), "depth": ramp})

    # The raw file, as any EXR reader sees it ...
    channels = OpenEXR.File(str(path), separate_channels=True).channels()
    np.testing.assert_array_equal(channels["R"].pixels[0], ramp[0])
    np.testing.assert_array_equal(channels["depth.Z"].pixels[-1], ramp[-1])
    # ... and through read_exr.
    read, _ = read_exr(path)
    np.testing.assert_array_equal(read["depth"], ramp)
    assert read["beauty"][0, 0, 0] == 0  # top-left
    assert read["beauty"][-1, -1, 0] == (HEIGHT - 1) * 100 + WIDTH - 1  # bottom-right


# --- atomicity --------------------------------------------------------------


def test_failed_replace_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*args: object) -> None:
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="simulated"):
        write_exr(tmp_path / "render.exr", _layers())

    assert list(tmp_path.iterdir()) == []


def test_failed_encode_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    class Exploding:
        def __init__(self, header: object, channels: object) -> None:
            pass

        def write(self, file: object) -> None:
            file.write(b"v/1\x01partial")  # type: ignore[attr-defined]
            raise RuntimeError("simulated encoder failure")

    monkeypatch.setattr(exr.OpenEXR, "File", Exploding)
    with pytest.raises(RuntimeError, match="simulated"):
        write_exr(tmp_path / "render.exr", _layers())

    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_existing_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_exr(tmp_path / "render.exr", _layers(seed=0), ATTRIBUTES)
    before = path.read_bytes()

    def fail(*args: object) -> None:
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="simulated"):
        write_exr(path, _layers(seed=1))

    assert path.read_bytes() == before
    assert _leftovers(tmp_path) == []


def test_successful_write_replaces_and_cleans_up(tmp_path: Path) -> None:
    path = write_exr(tmp_path / "render.exr", _layers(seed=0))
    write_exr(path, _layers(seed=1))

    read, _ = read_exr(path)
    np.testing.assert_array_equal(read["beauty"], _layers(seed=1)["beauty"])
    assert _leftovers(tmp_path) == []


def test_nonfinite_data_is_a_programming_error(tmp_path: Path) -> None:
    layers = _layers()
    layers["specular"][2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="specular") as info:
        write_exr(tmp_path / "render.exr", layers)
    assert not isinstance(info.value, BadInputError)
    assert list(tmp_path.iterdir()) == []


def test_float32_overflow_is_nonfinite(tmp_path: Path) -> None:
    depth = np.full((HEIGHT, WIDTH), 1e300)  # finite in float64, inf in float32
    with pytest.raises(ValueError, match="depth"):
        write_exr(tmp_path / "render.exr", {"depth": depth})


# --- bad input --------------------------------------------------------------


def test_missing_directory(tmp_path: Path) -> None:
    path = tmp_path / "no" / "such" / "render.exr"
    with pytest.raises(BadInputError, match="does not exist"):
        write_exr(path, _layers())


def test_directory_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(BadInputError, match="file"):
        write_exr(tmp_path / "file" / "render.exr", _layers())


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root ignores permissions"
)
def test_unwritable_directory(tmp_path: Path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    try:
        with pytest.raises(BadInputError, match="not writable"):
            write_exr(locked / "render.exr", _layers())
    finally:
        locked.chmod(0o700)


def test_unwritable_directory_simulated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Works as root too: os.open is refused as it would be by the file system.
    real_open = os.open

    def refuse(path: object, flags: int, *args: object) -> int:
        if exr.TEMPORARY_NAME.match(Path(path).name):
            raise PermissionError(13, "Permission denied")
        return real_open(path, flags, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "open", refuse)
    with pytest.raises(BadInputError, match=r"render\.exr.*not writable"):
        write_exr(tmp_path / "render.exr", _layers())


@pytest.mark.parametrize(
    ("name", "layers", "match"),
    [
        ("render.png", {"beauty": np.zeros((2, 2, 3))}, "'.png'"),  # wrong suffix
        ("render", {"beauty": np.zeros((2, 2, 3))}, "suffix"),  # no suffix
        ("a.exr", {}, "no layers"),
        ("a.exr", {"beauty": np.zeros((0, 4, 3))}, "empty"),  # zero height
        ("a.exr", {"beauty": np.zeros((4, 0, 3))}, "empty"),  # zero width
        ("a.exr", {"beauty": np.zeros((2, 2, 4))}, r"\(2, 2, 4\)"),  # RGBA
        ("a.exr", {"beauty": np.zeros(4)}, r"\(4,\)"),  # 1-D
        ("a.exr", {"depth": np.zeros((2, 2, 3))}, "'depth' has 3 channels"),
        (
            "a.exr",
            {"beauty": np.zeros((2, 2, 3)), "depth": np.zeros((3, 2))},
            "'depth' is 3x2",
        ),
        ("a.exr", {"": np.zeros((2, 2))}, "layer name"),
    ],
)
def test_bad_layers(tmp_path: Path, name: str, layers: dict, match: str) -> None:
    path = tmp_path / name
    with pytest.raises(BadInputError, match=match) as info:
        write_exr(path, layers)
    assert str(path) in str(info.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("key", ["compression", "channels", ""])
def test_reserved_attribute(tmp_path: Path, key: str) -> None:
    with pytest.raises(BadInputError, match="reserved"):
        write_exr(tmp_path / "a.exr", {"depth": np.zeros((2, 2))}, {key: "x"})


def test_non_string_attribute(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match=r"localillum\.spp"):
        write_exr(tmp_path / "a.exr", {"depth": np.zeros((2, 2))}, {"localillum.spp": 16})  # type: ignore[dict-item]


# --- reading damaged files --------------------------------------------------


def test_truncated_file(tmp_path: Path) -> None:
    path = write_exr(tmp_path / "render.exr", _layers(), ATTRIBUTES)
    assert is_complete_exr(path)
    size = path.stat().st_size
    with path.open("r+b") as file:
        file.truncate(size // 2)

    assert not is_complete_exr(path)
    with pytest.raises(BadInputError, match=r"render\.exr"):
        read_exr(path)


@pytest.mark.parametrize("keep", [0.99, 0.9, 0.25, 0.01])
def test_truncated_anywhere_is_incomplete(tmp_path: Path, keep: float) -> None:
    path = write_exr(tmp_path / "render.exr", _layers())
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    assert not is_complete_exr(path)


@pytest.mark.parametrize("content", [b"", b"not an exr file", b"v/1\x01" + bytes(100)])
def test_corrupt_file(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "junk.exr"
    path.write_bytes(content)
    assert not is_complete_exr(path)
    with pytest.raises(BadInputError, match=r"junk\.exr"):
        read_exr(path)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "missing.exr"
    assert not is_complete_exr(path)
    with pytest.raises(BadInputError, match=r"missing\.exr.*does not exist"):
        read_exr(path)


def test_is_complete_requires_layers(tmp_path: Path) -> None:
    path = write_exr(tmp_path / "depth_only.exr", {"depth": np.ones((HEIGHT, WIDTH))})
    assert is_complete_exr(path, required_layers=("depth",))
    assert not is_complete_exr(path)  # no beauty
    assert not is_complete_exr(path, required_layers=("depth", "normal"))


def test_is_complete_rejects_nonfinite(tmp_path: Path) -> None:
    # A foreign writer can store NaN; write_exr refuses to.
    path = tmp_path / "nan.exr"
    beauty = np.ones((HEIGHT, WIDTH), dtype=np.float32)
    beauty[1, 1] = np.nan
    OpenEXR.File(
        {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
        {"R": beauty, "G": beauty, "B": beauty},
    ).write(str(path))

    assert not is_complete_exr(path)
    layers, _ = read_exr(path)  # read_exr itself passes NaN through
    assert np.isnan(layers["beauty"][1, 1]).all()


def test_read_rejects_unknown_channel_layout(tmp_path: Path) -> None:
    path = tmp_path / "rgba.exr"
    plane = np.zeros((2, 2), dtype=np.float32)
    OpenEXR.File(
        {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
        {"R": plane, "G": plane, "B": plane, "A": plane},
    ).write(str(path))
    with pytest.raises(BadInputError, match=r"rgba\.exr.*'beauty'"):
        read_exr(path)


# --- temporary names, interrupts, OS errors ---------------------------------


@pytest.mark.parametrize("length", [5, 200, 245, 255])
def test_a_legal_name_has_a_legal_temporary_name(tmp_path: Path, length: int) -> None:
    name = "é" * ((length - 4) // 2) + "x" * ((length - 4) % 2) + ".exr"  # 2-byte characters
    assert len(name.encode()) == length
    tmp = exr.temporary_name(name)
    assert len(os.fsencode(tmp)) <= 255 and exr.TEMPORARY_NAME.match(tmp)
    assert os.fsencode(tmp).startswith(b"." + os.fsencode(name)[:100])
    write_exr(tmp_path / name, _layers())
    assert [p.name for p in tmp_path.iterdir()] == [name]


@pytest.mark.parametrize(
    "name", [".x.backup_1.tmp", ".notes.txt.0123456789ab.tmp", "a.0123456789ab.localillum-tmp"]
)
def test_only_localillum_temporaries_match(name: str) -> None:
    assert not exr.TEMPORARY_NAME.match(name)


def test_a_name_longer_than_the_file_system_allows_is_bad_input(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="256 bytes long, more than the 255"):
        exr.check_output_name(tmp_path / ("n" * 252 + ".exr"))
    with pytest.raises(BadInputError, match="256 bytes"):
        write_exr(tmp_path / ("n" * 252 + ".exr"), _layers())


def test_remove_temporaries_removes_the_open_ones(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):  # the rename finds nothing to move: no output
        with exr.atomic_output(tmp_path / "a.exr") as f:
            f.write(b"partial")
            assert len(_leftovers(tmp_path)) == 1
            assert exr.remove_temporaries() == 1  # what an interrupt does
            assert _leftovers(tmp_path) == []
    assert list(tmp_path.iterdir()) == []


def test_a_failed_write_names_the_output_and_the_reason(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def full(fd: int) -> None:
        raise OSError(28, "No space left on device")  # names no file, as write(2) does

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as info:
        write_exr(tmp_path / "render.exr", _layers())
    assert info.value.errno == 28 and info.value.filename == str(tmp_path / "render.exr")
    assert list(tmp_path.iterdir()) == []
