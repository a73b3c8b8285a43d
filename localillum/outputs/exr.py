"""Multi-layer OpenEXR output (docs/design.md §6).

A render is stored as one single-part, scanline, ZIP-compressed, float32
OpenEXR file. Each layer is a group of channels named ``<layer>.<suffix>``
(:data:`LAYER_CHANNELS`); the beauty image uses the top-level channels
``R, G, B`` so that any viewer shows it by default. Row 0 of every array is
the top of the image, as in Mitsuba's film (``lineOrder`` is
``INCREASING_Y`` and the data window starts at the origin). The ``coverage``
layer is the top-level ``A`` channel (1 where a primary ray hit a surface), so
viewers show an RGBA image.

Header attributes are typed as OpenEXR types them (:func:`write_exr`):
``int``, ``float``, ``string``, ``m44f`` (4×4 matrices such as
``worldToCamera`` / ``worldToNDC``), ``v2i`` / ``v2f`` and
``chromaticities``. Every file states its colour space: the pixels are linear
Rec. 709 / sRGB primaries with a D65 white (:data:`REC709_CHROMATICITIES`),
written unless the caller gives other chromaticities.

Files are written atomically (:func:`localillum.outputs.files.atomic_output`:
a temporary name, then a rename), so that a crash, an error or an interrupt
leaves either the previous file or no file, never a partial one.
:func:`is_complete_exr` tells a batch driver whether an existing output can
be kept.

OpenEXR compresses and decompresses blocks on its global thread pool, which
the Python binding leaves at 0 threads (serial): :func:`write_exr` and
:func:`read_exr` give it one thread per CPU this process may use
(:data:`EXR_THREADS`), which halves a ZIP write on 2 cores (``localillum
bench``, EXR table). The bytes are the same: blocks are compressed
independently.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import OpenEXR

from localillum.errors import BadInputError

# the file-safety helpers live in outputs/files.py; their names stay importable
# from here for the callers that still do (commands, batch)
from .files import (  # noqa: F401  (re-exported)
    TEMPORARY_NAME,
    TEMPORARY_SUFFIX,
    atomic_output,
    atomic_write,
    check_output_name,
    name_max,
    remove_temporaries,
    temporary_name,
)

__all__ = [
    "BEAUTY",
    "COMPRESSIONS",
    "COVERAGE",
    "DEFAULT_COMPRESSION",
    "LAYER_CHANNELS",
    "REC709_CHROMATICITIES",
    "TEMPORARY_NAME",
    "ZIP_LEVEL",
    "atomic_output",
    "atomic_write",
    "channel_names",
    "check_output_name",
    "exr_attributes",
    "is_complete_exr",
    "read_exr",
    "remove_temporaries",
    "write_exr",
]

BEAUTY = "beauty"
"""Name of the layer stored in the top-level ``R, G, B`` channels."""

COMPRESSIONS: Mapping[str, object] = {
    "zip": OpenEXR.ZIP_COMPRESSION,  # zlib, 16 scanlines per block (the default)
    "zips": OpenEXR.ZIPS_COMPRESSION,  # zlib, 1 scanline per block
    "piz": OpenEXR.PIZ_COMPRESSION,  # wavelet + Huffman
    "dwaa": OpenEXR.DWAA_COMPRESSION,  # lossy (DCT), 32 scanlines per block
    "none": OpenEXR.NO_COMPRESSION,
}
"""EXR compressions :func:`write_exr` offers, by name (all lossless but ``dwaa``)."""

#: threads of OpenEXR's global pool (the CPUs this process may run on)
EXR_THREADS = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


ZIP_LEVEL = 1
"""Deflate level of ZIP / ZIPS blocks: 1, the fastest. On a 1024×768 render's
default layers (4 float32 channels, 2 threads, 15 interleaved writes) it
takes 101 ms of CPU against 121 ms at OpenEXR's default level, for a file
1.4 % larger (5.35 vs 5.28 MB); the pixels are the same (deflate is
lossless) and any ZIP reader reads it. A batch sweep's marginal cost per job
is mostly this compression (docs/design.md §6)."""

_ZIP_LEVEL_SET: list[int] = []


def _set_zip_level(level: int) -> bool:
    """Set the default deflate level of new ZIP parts through OpenEXR's C API
    (``exr_set_default_zip_compression_level``, which the Python binding does
    not wrap) in the binding's own library; False where it lacks the call
    (then OpenEXR's default level is used: the same pixels, a slower write)."""
    import ctypes

    try:
        setter = ctypes.CDLL(OpenEXR.__file__).exr_set_default_zip_compression_level
    except (OSError, AttributeError):
        return False
    setter.argtypes, setter.restype = [ctypes.c_int], None
    setter(int(level))
    return True


def _use_threads() -> None:
    """Give OpenEXR's global thread pool :data:`EXR_THREADS` threads, and its
    ZIP blocks :data:`ZIP_LEVEL` (once)."""
    if OpenEXR.global_thread_count() != EXR_THREADS:
        OpenEXR.set_global_thread_count(int(EXR_THREADS or 1))
    if _ZIP_LEVEL_SET != [ZIP_LEVEL]:
        _set_zip_level(ZIP_LEVEL)
        _ZIP_LEVEL_SET[:] = [ZIP_LEVEL]


DEFAULT_COMPRESSION = "zip"
"""Chosen from ``localillum bench``'s read-back / EXR write table (23 float32
channels of a render): ``zip`` is the fastest lossless codec that compresses
(about 3:1, 30 MB per megapixel), ``zips`` is as large and about 10 % slower,
``piz`` 4 % smaller but about twice as slow to write, ``dwaa`` lossy
(positions, depths and normals change), ``none`` about 5x faster to write but
3x larger. It is also docs/design.md §6's contract.

Measured again on a real 1024×768 render's default layers (beauty +
coverage, 4 float32 channels; 2 threads, a shared 2-core machine, medians of
7 interleaved writes, CPU time): ZIP 128 ms and 5.27 MB, ZIPS 145 ms / 6.01
MB, PIZ 304 ms / 5.05 MB, RLE 57 ms / 7.77 MB, none 30 ms / 12.6 MB. OpenEXR
3.4's ZSTD (86 ms / 2.72 MB) and HTJ2K (61 ms / 2.10 MB) are lossless on
these data, faster and smaller, but Mitsuba 3.9.1's ``mi.Bitmap`` (and every
reader before OpenEXR 3.4) cannot open them, so ZIP stays. The binding
releases the GIL while it compresses (a thread sleeping 1 ms at a time woke
at most ~4 ms late during a 250 ms write to a file object, as here): a
batch's writer thread does not block the shading thread; it competes with
it for the CPUs."""

ENCODE_IN_MEMORY_BYTES = 256 * 2**20
"""Files of up to this many bytes of pixel data are encoded into memory and
written with one ``write``; larger ones are streamed to the file. The binding
writes a file object chunk by chunk, taking the GIL for each chunk: in a
batch, whose main thread shades while the writer thread writes, that waiting
made a 1024×768 RGBA ZIP write 91 ms instead of 78 (quiet machine, medians
of 9); the compressed copy is at most about this size (ZIP compresses
render layers about 3:1, docs/design.md §6)."""

COVERAGE = "coverage"
"""Name of the layer stored in the top-level ``A`` channel (alpha)."""

#: layers whose channels carry no ``<layer>.`` prefix
_TOP_LEVEL = {"R": BEAUTY, "G": BEAUTY, "B": BEAUTY, "A": COVERAGE}

REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
"""CIE xy of the red, green and blue primaries and of the white point of
linear Rec. 709 / sRGB with a D65 white (ITU-R BT.709-6, table 1; IEC
61966-2-1), in OpenEXR's ``chromaticities`` order (red x, y, green x, y,
blue x, y, white x, y). Mitsuba's RGB variants render in these primaries."""

_RGB = ("R", "G", "B")
_XYZ = ("X", "Y", "Z")
_SCALAR = ("Y",)

LAYER_CHANNELS: Mapping[str, tuple[str, ...]] = {
    BEAUTY: _RGB,  # top-level R, G, B (no prefix)
    "ambient": _RGB,
    "diffuse": _RGB,
    "specular": _RGB,
    "emission": _RGB,  # directly visible emitters and the background
    "albedo": _RGB,  # k_d
    "position": _XYZ,  # world space
    "normal": _XYZ,  # shading normal, world space
    "depth": ("Z",),  # distance along the primary ray
    COVERAGE: ("A",),  # top-level A: 1 where a primary ray hit a surface
}
"""Channel suffixes of the layers named in the design contract.

Any other layer is stored as ``.R, .G, .B`` when it has three channels and
as ``.Y`` when it has one (e.g. ``variance.R``, ``delta_e.Y``, ``flip.Y``).
"""

# Attributes that describe the file's structure: not returned by read_exr.
_STRUCTURAL_ATTRIBUTES = frozenset(
    {
        "channels",
        "chunkCount",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "pixelAspectRatio",
        "screenWindowCenter",
        "screenWindowWidth",
        "tiles",
        "type",
        "version",
    }
)

# Attributes that OpenEXR itself defines; user attributes must not shadow them.
_RESERVED_ATTRIBUTES = _STRUCTURAL_ATTRIBUTES | {"name"}


def channel_names(layer: str, n_channels: int) -> tuple[str, ...]:
    """Return the EXR channel names of a layer.

    Parameters
    ----------
    layer
        Layer name, e.g. ``"beauty"``, ``"depth"`` or ``"delta_e"``.
    n_channels
        Number of channels of the layer's array (1 or 3).

    Returns
    -------
    tuple of str
        Full channel names, in array order.

    Raises
    ------
    BadInputError
        If the channel count does not fit the layer.

    Examples
    --------
    >>> channel_names("beauty", 3)
    ('R', 'G', 'B')
    >>> channel_names("normal", 3)
    ('normal.X', 'normal.Y', 'normal.Z')
    >>> channel_names("flip", 1)
    ('flip.Y',)
    """
    names = _channel_names(layer, n_channels)
    if names is None:
        raise BadInputError(
            f"Layer {layer!r} has {n_channels} channels, expected {_expected_channels(layer)}."
        )
    return names


def _channel_names(layer: str, n_channels: int) -> tuple[str, ...] | None:
    """:func:`channel_names`, or None when the channel count does not fit."""
    suffixes = LAYER_CHANNELS.get(layer) or {3: _RGB, 1: _SCALAR}.get(n_channels)
    if suffixes is None or len(suffixes) != n_channels:
        return None
    if layer in (BEAUTY, COVERAGE):
        return suffixes
    return tuple(f"{layer}.{suffix}" for suffix in suffixes)


def _expected_channels(layer: str) -> str:
    known = LAYER_CHANNELS.get(layer)
    return "1 or 3" if known is None else str(len(known))


def _check_exr_suffix(path: Path) -> None:
    if path.suffix.lower() != ".exr":
        raise BadInputError(f"Cannot write {path}: the suffix {path.suffix!r} is not '.exr'.")


def _layer_channels(
    path: Path, name: str, array: np.ndarray
) -> tuple[tuple[int, int], dict[str, np.ndarray]]:
    """Validate one layer and split it into float32 channel planes."""
    if not isinstance(name, str) or not name or name.startswith(".") or name.endswith("."):
        raise BadInputError(f"Cannot write {path}: invalid layer name {name!r}.")
    if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise TypeError(
            f"Layer {name!r} of {path} has dtype {array.dtype}, expected a real number type."
        )
    if array.ndim == 2:
        array = array[..., np.newaxis]
    if array.ndim != 3 or array.shape[2] not in (1, 3):
        raise BadInputError(
            f"Cannot write {path}: layer {name!r} has shape {array.shape},"
            " expected HxW, HxWx1 or HxWx3."
        )
    height, width, n_channels = array.shape
    if height == 0 or width == 0:
        raise BadInputError(f"Cannot write {path}: layer {name!r} is empty (shape {array.shape}).")
    names = _channel_names(name, n_channels)
    if names is None:
        raise BadInputError(
            f"Cannot write {path}: layer {name!r} has {n_channels} channels,"
            f" expected {_expected_channels(name)}."
        )
    with np.errstate(over="ignore"):  # no copy of float32 input (render layers)
        planes = array.astype(np.float32, copy=False)
    if not np.isfinite(planes).all():
        raise ValueError(
            f"Layer {name!r} written to {path} contains NaN or infinite values"
            " (after conversion to float32)."
        )
    channels = {channel: np.ascontiguousarray(planes[..., i]) for i, channel in enumerate(names)}
    return (height, width), channels


def write_exr(
    path: str | os.PathLike[str],
    layers: Mapping[str, np.ndarray],
    attributes: Mapping[str, object] | None = None,
    compression: str = DEFAULT_COMPRESSION,
) -> Path:
    """Write layers and typed header attributes to a float32 OpenEXR file.

    Parameters
    ----------
    path
        Output path, ending in ``.exr``; its directory must exist.
    layers
        Layer name → array of shape HxWx3 or HxW (or HxWx1), in the units of
        the layer (radiance [W/(m²·sr)] for ``beauty``/``ambient``/
        ``diffuse``/``specular``, metres for ``position`` and ``depth``).
        Row 0 is the top of the image. All layers share H and W. Channel
        names follow :data:`LAYER_CHANNELS`.
    attributes
        Header attributes under their exact names, typed as in
        :func:`exr_attributes` (``str`` → string, ``int`` → int, ``float`` →
        float, a 4×4 array → m44f, …), e.g. ``{"localillum.version": "0.1.0",
        "localillum.spp": 16}``. ``chromaticities`` defaults to
        :data:`REC709_CHROMATICITIES`.
    compression
        A name of :data:`COMPRESSIONS` (default :data:`DEFAULT_COMPRESSION`).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    BadInputError
        If the suffix is not ``.exr``, the directory is missing or not
        writable, a layer has a bad name, shape or channel count, layers
        differ in size, an image is empty, or an attribute name is empty or
        reserved by OpenEXR.
    TypeError
        If a layer is not numeric or an attribute value has no OpenEXR type.
    ValueError
        If a layer contains NaN or infinite values (a programming error).

    Notes
    -----
    The file is single-part scanline, ZIP-compressed (16 rows per block) by
    default, pixel type FLOAT, written atomically (:func:`atomic_output`).
    A layer whose channels are contiguous planes (the render's layers) is
    written without a copy.
    """
    path = Path(path)
    _check_exr_suffix(path)
    if compression not in COMPRESSIONS:
        raise BadInputError(
            f"Cannot write {path}: compression {compression!r} is not one of"
            f" {', '.join(COMPRESSIONS)}."
        )
    if not layers:
        raise BadInputError(f"Cannot write {path}: no layers were given.")

    channels: dict[str, np.ndarray] = {}
    size: tuple[int, int] | None = None
    first = ""
    for name, array in layers.items():
        layer_size, layer_channels = _layer_channels(path, name, np.asarray(array))
        if size is None:
            size, first = layer_size, name
        elif layer_size != size:
            raise BadInputError(
                f"Cannot write {path}: layer {name!r} is"
                f" {layer_size[0]}x{layer_size[1]}"
                f" pixels but layer {first!r} is {size[0]}x{size[1]}."
            )
        channels.update(layer_channels)

    header: dict[str, object] = {
        "compression": COMPRESSIONS[compression],
        "type": OpenEXR.scanlineimage,
        "lineOrder": OpenEXR.INCREASING_Y,
    }
    header.update(exr_attributes(path, attributes))

    image = OpenEXR.File(header, channels)
    _use_threads()
    raw = 4 * sum(np.asarray(a).size for a in layers.values())  # float32 pixel bytes
    with atomic_output(path) as file:
        if raw > ENCODE_IN_MEMORY_BYTES:
            image.write(file)  # streamed: no second copy of a large file
        else:
            encoded = io.BytesIO()
            image.write(encoded)
            file.write(encoded.getbuffer())
    return path


_INT32 = (-(2**31), 2**31 - 1)


def exr_attributes(
    path: str | os.PathLike[str], attributes: Mapping[str, object] | None
) -> dict[str, object]:
    """Header values for the OpenEXR bindings, typed as OpenEXR types them.

    ==========================  ======================  =========================
    Python value                OpenEXR type            example
    ==========================  ======================  =========================
    ``str``                     ``string``              ``localillum.model``
    ``bool``                    ``string`` true/false   ``localillum.shadows``
    ``int`` (int32 range)       ``int``                 ``localillum.spp``
    ``float`` (finite)          ``float``               ``localillum.exponent``
    4×4 / 3×3 array             ``m44f`` / ``m33f``     ``worldToCamera``
    2 or 3 integers (array)     ``v2i`` / ``v3i``       ``localillum.resolution``
    2 or 3 reals (array)        ``v2f`` / ``v3f``
    8 reals, ``chromaticities`` ``chromaticities``      :data:`REC709_CHROMATICITIES`
    ==========================  ======================  =========================

    OpenEXR has no boolean type, so booleans are the strings ``"true"`` and
    ``"false"``. ``chromaticities`` is added (Rec. 709) when absent.

    Raises
    ------
    BadInputError
        An attribute name is empty or reserved by OpenEXR.
    TypeError
        A value has no OpenEXR type (e.g. ``None``, a dict).
    ValueError
        A number is NaN, infinite or out of the int32 range.
    """
    out: dict[str, object] = {"chromaticities": REC709_CHROMATICITIES}
    for key, value in (attributes or {}).items():
        if not isinstance(key, str) or not key or key in _RESERVED_ATTRIBUTES:
            raise BadInputError(
                f"Cannot write {path}: the attribute name {key!r} is empty or reserved."
            )
        out[key] = _attribute_value(path, key, value)
    return out


def _attribute_value(path, key: str, value: object) -> object:
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if key == "chromaticities":
        xy = tuple(float(v) for v in np.asarray(value, np.float64).reshape(-1))
        if len(xy) != 8 or not all(np.isfinite(xy)):
            raise ValueError(f"Attribute {key!r} of {path} must be 8 finite CIE xy values.")
        return xy
    if isinstance(value, (int, np.integer)):
        if not _INT32[0] <= int(value) <= _INT32[1]:
            raise ValueError(f"Attribute {key!r} of {path} = {value} is outside the int32 range.")
        return int(value)
    if isinstance(value, (float, np.floating)):
        if not np.isfinite(value):
            raise ValueError(f"Attribute {key!r} of {path} = {value} is not finite.")
        return float(value)
    if isinstance(value, (np.ndarray, tuple, list)):
        a = np.asarray(value)
        # C order: the bindings read the buffer row by row (a transposed view
        # would otherwise be stored transposed)
        if a.dtype.kind in "iu" and a.shape in ((2,), (3,)):
            return np.ascontiguousarray(a, dtype=np.int32)
        if a.dtype.kind in "iuf" and a.shape in ((2,), (3,), (3, 3), (4, 4)):
            a = np.ascontiguousarray(a, dtype=np.float32)
            if not np.isfinite(a).all():
                raise ValueError(f"Attribute {key!r} of {path} has NaN or infinite values.")
            return a
    raise TypeError(
        f"Attribute {key!r} of {path} is a {type(value).__name__}, which has no OpenEXR "
        "type (use str, int, float, a 2/3-vector or a 3x3/4x4 matrix)."
    )


def _group_channels(path: Path, names: list[str]) -> dict[str, list[tuple[str, str]]]:
    """Group channel names into layers: ``{layer: [(suffix, channel), ...]}``."""
    groups: dict[str, list[tuple[str, str]]] = {}
    for channel in names:
        layer, _, suffix = channel.rpartition(".")
        if not layer:
            layer = _TOP_LEVEL.get(channel, BEAUTY)
        if layer in (BEAUTY, COVERAGE) and channel != suffix:
            raise BadInputError(
                f"EXR file {path} has a channel {channel!r} that clashes with"
                " the top-level beauty channels."
            )
        groups.setdefault(layer, []).append((suffix, channel))
    return groups


def _order_suffixes(path: Path, layer: str, suffixes: set[str]) -> tuple[str, ...]:
    """Array order of a layer's channel suffixes."""
    known = LAYER_CHANNELS.get(layer)
    candidates = (known,) if known is not None else (_RGB, _XYZ)
    for order in candidates:
        if suffixes == set(order):
            return order
    if known is None and len(suffixes) == 1:
        return tuple(suffixes)
    raise BadInputError(
        f"EXR file {path} has channels {sorted(suffixes)} for layer {layer!r},"
        f" expected {list(known) if known else 'R,G,B, X,Y,Z or a single channel'}."
    )


def read_exr(
    path: str | os.PathLike[str],
    data: bytes | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Read a file written by :func:`write_exr`.

    Parameters
    ----------
    path
        Path of an OpenEXR file.
    data
        The file's bytes, already read (a read-ahead thread's,
        :class:`localillum.validation.references.ReferenceReadAhead`): decoded
        from memory as the file would be; ``path`` names it in errors.

    Returns
    -------
    layers : dict of str to numpy.ndarray
        Layer name → float32 array, HxWx3 for three-channel layers (in
        ``R, G, B`` or ``X, Y, Z`` order) and HxW for one-channel layers;
        the top-level ``R, G, B`` channels are returned as ``"beauty"``.
        Row 0 is the top of the image.
    attributes : dict of str to object
        Every header attribute except the structural ones (channels,
        compression, windows, line order, …), typed as stored: ``str``,
        ``int``, ``float``, a NumPy array (``m44f``, ``v2i``, …) or a tuple
        (``chromaticities``).

    Raises
    ------
    BadInputError
        If the file is missing, truncated or corrupt, or its channels do not
        form layers as :data:`LAYER_CHANNELS` describes.

    Notes
    -----
    Only the first part of a multi-part file is read; half and uint
    channels are converted to float32.
    """
    path = Path(path)
    if data is None and not path.is_file():
        if not os.path.lexists(path):
            raise BadInputError(f"Cannot read {path}: the file does not exist.")
        kind = "a directory" if path.is_dir() else "not a regular file (a FIFO, socket or device)"
        raise BadInputError(f"Cannot read {path}: it is {kind}.")
    _use_threads()
    try:
        # Copy out inside the block: leaving it clears the header and channels.
        with _c_output_captured() as said:
            source = str(path) if data is None else io.BytesIO(data)
            with OpenEXR.File(source, separate_channels=True) as image:
                header = dict(image.header())
                planes = {name: c.pixels for name, c in image.channels().items()}
    except Exception as exc:  # the bindings raise RuntimeError and ValueError
        code = re.search(r"\((EXR_ERR_[A-Z_]+)\)", said.get("text", ""))
        why = f" ({code.group(1)})" if code else ""
        raise BadInputError(
            f"Cannot read {path}: it is truncated or not a valid OpenEXR file{why}."
        ) from exc

    layers: dict[str, np.ndarray] = {}
    for layer, members in _group_channels(path, sorted(planes)).items():
        by_suffix = dict(members)
        order = _order_suffixes(path, layer, set(by_suffix))
        arrays = [np.asarray(planes[by_suffix[s]], dtype=np.float32) for s in order]
        if len({a.shape for a in arrays}) != 1 or arrays[0].ndim != 2:
            raise BadInputError(
                f"EXR file {path} has subsampled or mis-shaped channels in layer {layer!r}."
            )
        layers[layer] = arrays[0] if len(arrays) == 1 else np.stack(arrays, axis=-1)
    attributes = {k: v for k, v in header.items() if k not in _STRUCTURAL_ATTRIBUTES}
    return layers, attributes


@contextlib.contextmanager
def _c_output_captured():
    """Capture what C code prints on file descriptors 1 and 2 in the block
    (OpenEXR's decoder prints a raw line for a corrupt chunk before the
    binding raises); yields a dict whose ``text`` is set after the block.
    The messages of a good read are dropped; a failed read's name its cause."""
    import tempfile

    said: dict[str, str] = {}
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    python_side = io.StringIO()  # the binding prints its warning through sys.stdout
    with tempfile.TemporaryFile() as sink:
        saved = [os.dup(1), os.dup(2)]
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            try:
                with (
                    contextlib.redirect_stdout(python_side),
                    contextlib.redirect_stderr(python_side),
                ):
                    yield said
            finally:
                _flush_c_stdio()  # C++'s std::cout writes through C's stdout buffer
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                sink.seek(0)
                said["text"] = sink.read(4096).decode("utf-8", "replace")
                said["text"] += python_side.getvalue()[:4096]
        finally:
            for fd in saved:
                os.close(fd)


def _flush_c_stdio() -> None:
    """``fflush(NULL)``: C's buffered output (and so C++'s) out now."""
    import ctypes

    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)


def is_complete_exr(
    path: str | os.PathLike[str],
    required_layers: tuple[str, ...] = (BEAUTY,),
) -> bool:
    """Tell whether an EXR file is complete and usable.

    Used by batch jobs to decide whether an output left by an earlier
    (possibly crashed) run must be rendered again.

    Parameters
    ----------
    path
        Path of an OpenEXR file.
    required_layers
        Layers that must be present.

    Returns
    -------
    bool
        True only if the file opens, all its pixel data decodes, every
        required layer is present and every pixel value is finite. Never
        raises for a missing, truncated or corrupt file.
    """
    try:
        layers, _ = read_exr(path)
    except Exception:  # noqa: BLE001 - any failure means "redo the job"
        return False
    if any(layer not in layers for layer in required_layers):
        return False
    return all(bool(np.isfinite(array).all()) for array in layers.values())
