"""Tests for :mod:`localillum.outputs.exr` (docs/design.md §6)."""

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
        "coverage",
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


@pytest.mark.parametrize("value", [None, {"a": 1}, object(), np.zeros((2, 5))])
def test_attribute_without_an_openexr_type(tmp_path: Path, value: object) -> None:
    with pytest.raises(TypeError, match=r"localillum\.x"):
        write_exr(tmp_path / "a.exr", {"depth": np.zeros((2, 2))}, {"localillum.x": value})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("value", [float("nan"), float("inf"), 2**31, -(2**31) - 1])
def test_attribute_number_out_of_range(tmp_path: Path, value: float) -> None:
    with pytest.raises(ValueError, match=r"localillum\.x"):
        write_exr(tmp_path / "a.exr", {"depth": np.zeros((2, 2))}, {"localillum.x": value})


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
    path = tmp_path / "rgbz.exr"
    plane = np.zeros((2, 2), dtype=np.float32)
    OpenEXR.File(
        {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
        {"R": plane, "G": plane, "B": plane, "Z": plane},
    ).write(str(path))
    with pytest.raises(BadInputError, match=r"rgbz\.exr.*'beauty'"):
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


# --- typed attributes, chromaticities, coverage as alpha --------------------


def _raw_attribute_types(path: Path) -> dict[str, str]:
    """Attribute name → OpenEXR type name, read from the header bytes.

    OpenEXR file layout (openexr.com, "OpenEXR File Layout"): magic number and
    version (8 bytes), then per attribute a 0-terminated name, a 0-terminated
    type name and a little-endian int32 size followed by the value; an empty
    name ends the header.
    """
    import struct

    data = path.read_bytes()
    types, i = {}, 8
    while data[i] != 0:
        j = data.index(b"\0", i)
        k = data.index(b"\0", j + 1)
        (size,) = struct.unpack("<i", data[k + 1 : k + 5])
        types[data[i:j].decode()] = data[j + 1 : k].decode()
        i = k + 5 + size
    return types


TYPED = {
    "localillum.spp": (16, "int"),
    "localillum.exponent": (30.5, "float"),
    "localillum.model": ("blinn-phong", "string"),
    "localillum.shadows": (True, "string"),  # OpenEXR has no boolean type
    "localillum.resolution": (np.array([7, 5], np.int32), "v2i"),
    "worldToCamera": (np.arange(16, dtype=np.float64).reshape(4, 4), "m44f"),
    # a transposed view (Fortran order) must be stored as the matrix it shows
    "worldToNDC": (np.arange(16, dtype=np.float64).reshape(4, 4).T, "m44f"),
}


def test_typed_attributes_round_trip(tmp_path: Path) -> None:
    path = write_exr(
        tmp_path / "typed.exr",
        {"depth": np.zeros((HEIGHT, WIDTH))},
        {k: v for k, (v, _) in TYPED.items()},
    )
    raw = _raw_attribute_types(path)
    _, attributes = read_exr(path)
    for key, (_, exr_type) in TYPED.items():
        assert raw[key] == exr_type, key
    assert attributes["localillum.spp"] == 16 and isinstance(attributes["localillum.spp"], int)
    assert attributes["localillum.exponent"] == 30.5
    assert attributes["localillum.shadows"] == "true"
    np.testing.assert_array_equal(attributes["localillum.resolution"], [7, 5])
    np.testing.assert_array_equal(attributes["worldToCamera"], np.arange(16).reshape(4, 4))
    np.testing.assert_array_equal(attributes["worldToNDC"], np.arange(16).reshape(4, 4).T)


def test_every_file_states_linear_rec709(tmp_path: Path) -> None:
    path = write_exr(tmp_path / "a.exr", {"beauty": np.zeros((HEIGHT, WIDTH, 3))})
    assert _raw_attribute_types(path)["chromaticities"] == "chromaticities"
    xy = read_exr(path)[1]["chromaticities"]
    # ITU-R BT.709-6 primaries and the D65 white point, CIE xy
    expected = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
    np.testing.assert_allclose(xy, expected, atol=1e-7)  # stored as float32


def test_coverage_is_the_alpha_channel(tmp_path: Path) -> None:
    cov = (np.arange(HEIGHT * WIDTH).reshape(HEIGHT, WIDTH) % 2).astype(np.float32)
    path = write_exr(
        tmp_path / "rgba.exr", {"beauty": np.ones((HEIGHT, WIDTH, 3)), "coverage": cov}
    )
    channels = OpenEXR.File(str(path), separate_channels=True).channels()
    assert sorted(channels) == ["A", "B", "G", "R"]  # any viewer shows RGBA
    np.testing.assert_array_equal(channels["A"].pixels, cov)
    layers, _ = read_exr(path)
    assert set(layers) == {"beauty", "coverage"}
    np.testing.assert_array_equal(layers["coverage"], cov)


# --- what a render and a reference record -----------------------------------

#: float32 positions (|p| ~ 10) projected through a float32 matrix [NDC units]
NDC_ATOL = 1e-5


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """``localillum render`` of the plugin example at 40x30, 2 spp (film filter on)."""
    from localillum.commands import main

    out = tmp_path_factory.mktemp("render") / "r.exr"
    scene = Path(__file__).resolve().parents[1] / "examples" / "phong_spheres.xml"
    argv = ["render", str(scene), "-o", str(out), "--resolution", "40x30", "--spp", "2"]
    assert main(argv + ["--no-shadows", "--seed", "3"]) == 0
    return out


def test_render_records_every_option_typed(rendered: Path) -> None:
    from dataclasses import fields

    from localillum.renderer import RenderConfig

    _, attrs = read_exr(rendered)
    raw = _raw_attribute_types(rendered)
    for f in fields(RenderConfig):
        if f.name != "exponent":  # recorded only when set
            assert f"localillum.{f.name}" in attrs, f.name
    assert attrs["localillum.spp"] == 2 and raw["localillum.spp"] == "int"
    assert attrs["localillum.seed"] == 3 and raw["localillum.seed"] == "int"
    assert attrs["localillum.shadows"] == "false"
    assert attrs["localillum.vertex_normals"] == "uniform"
    assert raw["localillum.resolution"] == "v2i"
    np.testing.assert_array_equal(attrs["localillum.resolution"], [40, 30])
    assert raw["worldToCamera"] == raw["worldToNDC"] == "m44f"
    assert raw["chromaticities"] == "chromaticities"


def test_render_writes_coverage_as_alpha(rendered: Path) -> None:
    channels = OpenEXR.File(str(rendered), separate_channels=True).channels()
    assert {"R", "G", "B", "A"} <= set(channels)
    a = channels["A"].pixels
    assert a.min() >= 0 and a.max() <= 1 and 0 < a.mean() < 1  # the sky is not covered


def test_world_to_ndc_projects_each_hit_onto_its_pixel(tmp_path: Path) -> None:
    """At 1 spp every primary ray goes through its pixel centre, so the
    ``position`` layer projected by ``worldToNDC`` (OpenEXR: row vectors,
    (0, 0) upper-left, (1, 1) lower-right) must land on the pixel centres,
    and ``worldToCamera`` must put hits in front (+z), right pixels at +x and
    top pixels at +y."""
    from localillum.commands import main

    out = tmp_path / "c.exr"
    scene = Path(__file__).resolve().parents[1] / "examples" / "phong_spheres.xml"
    assert (
        main(["render", str(scene), "-o", str(out), "--resolution", "40x30", "--layers", "all"])
        == 0
    )
    layers, attrs = read_exr(out)
    hit = layers["coverage"] > 0.5
    i, j = np.nonzero(hit)
    p = np.c_[layers["position"][i, j], np.ones(len(i))]
    q = p @ attrs["worldToNDC"].astype(np.float64)
    np.testing.assert_allclose(q[:, 0] / q[:, 3], (j + 0.5) / 40, atol=NDC_ATOL)
    np.testing.assert_allclose(q[:, 1] / q[:, 3], (i + 0.5) / 30, atol=NDC_ATOL)
    c = (p @ attrs["worldToCamera"].astype(np.float64))[:, :3]
    assert (c[:, 2] > 0).all()
    right, top = j > 20, i < 14
    assert (c[right, 0] > 0).all() and (c[j < 19, 0] < 0).all()
    assert (c[top, 1] > 0).all() and (c[i > 15, 1] < 0).all()


def test_reference_exr_records_how_it_was_made(tmp_path: Path) -> None:
    from localillum.commands import main

    out = tmp_path / "ref.exr"
    scene = Path(__file__).resolve().parents[1] / "examples" / "phong_spheres.xml"
    argv = ["reference", str(scene), "-o", str(out), "--resolution", "24x18", "--no-cache"]
    assert main(argv + ["--pixel-centres", "--seed", "5"]) == 0
    _, attrs = read_exr(out)
    raw = _raw_attribute_types(out)
    assert attrs["localillum.model"] == "mitsuba-direct"
    assert attrs["localillum.spp"] == 1 and raw["localillum.spp"] == "int"
    assert attrs["localillum.seed"] == 5 and attrs["localillum.emitters"] == 4
    assert attrs["localillum.reference"] == "pixel-centres"
    assert len(attrs["localillum.content_hash"]) == 64
    assert raw["worldToNDC"] == "m44f" and raw["chromaticities"] == "chromaticities"
    assert isinstance(attrs["localillum.render_time_s"], float)


def test_threaded_writes_are_byte_identical(tmp_path, monkeypatch):
    """OpenEXR's thread pool (EXR_THREADS) changes the speed, never the file."""
    rng = np.random.default_rng(3)
    layers = {"beauty": rng.random((67, 45, 3), dtype=np.float32)}
    files = []
    for threads in (1, 2):
        monkeypatch.setattr(exr, "EXR_THREADS", threads)
        files.append(write_exr(tmp_path / f"t{threads}.exr", layers, {"x": 1}).read_bytes())
        assert OpenEXR.global_thread_count() == threads
    assert files[0] == files[1]


def test_zip_blocks_use_the_fast_deflate_level_and_stay_lossless(tmp_path: Path) -> None:
    """write_exr deflates ZIP blocks at ZIP_LEVEL (1, the fastest): the file
    differs from the one it writes at OpenEXR's default level (-1), its
    pixels do not."""
    import localillum.outputs.exr as exr

    rng = np.random.default_rng(7)
    y, x = np.mgrid[0:96, 0:128].astype(np.float32)
    beauty = np.stack([np.sin(x / 9) + 1.5, np.cos(y / 7) + 1.5, x / 128], -1).astype(np.float32)
    beauty += rng.normal(0, 1e-3, beauty.shape).astype(np.float32)
    layers = {"beauty": beauty, "depth": (x + y).astype(np.float32)}
    fast = write_exr(tmp_path / "fast.exr", layers)
    assert exr.ZIP_LEVEL == 1 and exr._ZIP_LEVEL_SET == [1]
    assert exr._set_zip_level(-1)  # OpenEXR's default, until the next write sets ZIP_LEVEL
    try:
        default = write_exr(tmp_path / "default.exr", layers)
    finally:
        exr._ZIP_LEVEL_SET.clear()
    assert fast.stat().st_size != default.stat().st_size
    for path in (fast, default):
        got, _ = read_exr(path)
        assert np.array_equal(got["beauty"], beauty)
        assert np.array_equal(got["depth"], layers["depth"])
    assert write_exr(tmp_path / "again.exr", layers).read_bytes() == fast.read_bytes()


def test_a_file_encoded_in_memory_is_the_file_streamed(tmp_path: Path, monkeypatch) -> None:
    """Small files are encoded into memory and written at once, large ones
    streamed (``ENCODE_IN_MEMORY_BYTES``): the bytes are the same."""
    layers = _layers(seed=3)
    a = write_exr(tmp_path / "memory.exr", layers, ATTRIBUTES).read_bytes()
    monkeypatch.setattr(exr, "ENCODE_IN_MEMORY_BYTES", 0)
    b = write_exr(tmp_path / "streamed.exr", layers, ATTRIBUTES).read_bytes()
    assert a == b
