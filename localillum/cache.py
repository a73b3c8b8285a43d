"""The on-disk cache: an optimisation, never a failure.

The folder is ``$LOCALILLUM_CACHE`` (default ``~/.cache/localillum``), one
subfolder per kind of entry (``references``: Mitsuba references as EXR;
``planner``: ``--model auto`` calibrations as JSON), one file per key.

- **Unusable folder** (read-only, full, a file, no permission, …): one
  warning line on stderr, once per process, and the run goes on uncached.
- **Verified reads**: an entry is used only when it decodes, carries the
  key it is asked for (a renamed or foreign file is not used), the current
  :data:`SCHEMA`, the expected layers and shapes, and finite values. Any
  other entry is a miss: one warning line naming the file, the value is
  recomputed and the entry rewritten.
- **Atomic writes** (:func:`localillum.outputs.files.atomic_output`): a
  killed run leaves the previous entry or none, never a partial one.

Warnings go to the ``localillum.cache`` logger; with no logging configured
Python prints them on stderr as one line each.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ENV",
    "SCHEMA",
    "root",
    "entry_path",
    "read_exr",
    "write_exr",
    "read_json",
    "write_json",
    "finite_number",
]

#: environment variable naming the cache folder
ENV = "LOCALILLUM_CACHE"
#: version of the entry format; entries of another schema are recomputed
SCHEMA = 1
#: EXR header attributes / JSON fields that make an entry verifiable
KEY_ATTRIBUTE = "localillum.cache.key"
SCHEMA_ATTRIBUTE = "localillum.cache.schema"

log = logging.getLogger("localillum.cache")

# Folders (resolved) found unwritable in this process: warned once, not retried.
_UNWRITABLE: set[str] = set()


def root() -> Path:
    """The cache folder: ``$LOCALILLUM_CACHE``, else ``~/.cache/localillum``."""
    value = os.environ.get(ENV)
    return Path(value).expanduser() if value else Path.home() / ".cache" / "localillum"


def entry_path(kind: str, key: str, suffix: str) -> Path:
    """Where the entry ``key`` of ``kind`` lives (it may not exist)."""
    return root() / kind / f"{key}{suffix}"


def _warn(message: str) -> None:
    log.warning("localillum: warning: %s", " ".join(message.split()))


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return " ".join(str(exc).split()) or type(exc).__name__


def _writable_folder(kind: str) -> Path | None:
    """``root()/kind``, created; None (one warning per process) when it cannot be."""
    folder = root() / kind
    if str(root()) in _UNWRITABLE:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not folder.is_dir():
            raise NotADirectoryError(20, "Not a directory", str(folder))
    except OSError as exc:
        _give_up(folder, exc)
        return None
    return folder


def _give_up(path: Path, exc: BaseException) -> None:
    """Stop writing the cache in this process; one warning line."""
    if str(root()) in _UNWRITABLE:
        return
    _UNWRITABLE.add(str(root()))
    _warn(
        f"the cache folder {root()} is not usable ({path}: {_reason(exc)}); "
        f"running without caching (set {ENV} to a writable folder)"
    )


def _bad_entry(path: Path, why: str) -> None:
    _warn(f"ignoring the cache entry {path} ({why}); recomputing it")


# --------------------------------------------------------------------------- EXR entries


def read_exr(
    kind: str,
    key: str,
    shapes: Mapping[str, tuple[int, ...]],
    data: bytes | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
    """A verified EXR entry, or ``None`` (absent, or bad: warned).

    Parameters
    ----------
    kind, key
        The entry (:func:`entry_path`, ``.exr``).
    shapes
        Layer name → the array shape it must have, e.g.
        ``{"beauty": (h, w, 3), "variance": (h, w, 3)}``.
    data
        The entry file's bytes when a read-ahead already read them (None:
        read the file); decoded and verified exactly as the file.

    Returns
    -------
    (layers, attributes) as :func:`localillum.outputs.exr.read_exr`, or None.
    """
    from .errors import BadInputError
    from .outputs.exr import read_exr as read

    path = entry_path(kind, key, ".exr")
    try:
        if data is None and not path.is_file():
            return None
        layers, attrs = read(path, data)
    except (OSError, BadInputError) as exc:
        _bad_entry(path, f"unreadable: {_reason(exc)}")
        return None
    why = _exr_problem(key, shapes, layers, attrs)
    if why is not None:
        _bad_entry(path, why)
        return None
    return layers, attrs


def _exr_problem(key, shapes, layers, attrs) -> str | None:
    if str(attrs.get(KEY_ATTRIBUTE)) != key:
        return f"made for key {attrs.get(KEY_ATTRIBUTE)!s}, not {key}"
    if str(attrs.get(SCHEMA_ATTRIBUTE)) != str(SCHEMA):
        return f"schema {attrs.get(SCHEMA_ATTRIBUTE)!s}, not {SCHEMA}"
    for name, shape in shapes.items():
        if name not in layers:
            return f"no layer {name!r}"
        if tuple(layers[name].shape) != tuple(shape):
            return f"layer {name!r} has shape {tuple(layers[name].shape)}, expected {tuple(shape)}"
        if not np.isfinite(layers[name]).all():
            return f"layer {name!r} has NaN or infinite values"
    return None


def write_exr(
    kind: str,
    key: str,
    layers: Mapping[str, np.ndarray],
    attributes: Mapping[str, Any] | None = None,
) -> Path | None:
    """Store an EXR entry atomically; its path, or ``None`` when the cache
    cannot take it (one warning; the caller goes on with its value)."""
    from .errors import BadInputError
    from .outputs.exr import write_exr as write

    folder = _writable_folder(kind)
    if folder is None:
        return None
    path = folder / f"{key}.exr"
    attrs = {**(attributes or {}), KEY_ATTRIBUTE: key, SCHEMA_ATTRIBUTE: str(SCHEMA)}
    try:
        return write(path, layers, attrs)
    except (OSError, BadInputError) as exc:
        _give_up(path, exc)
        return None


# --------------------------------------------------------------------------- JSON entries


def read_json(
    kind: str,
    key: str,
    check: Callable[[Any], str | None] | None = None,
) -> Any | None:
    """A verified JSON entry's data, or ``None`` (absent, or bad: warned).

    The file is ``{"key": …, "schema": …, "data": …}``; ``check(data)``
    returns why the data is unusable (a sentence) or None. Non-finite
    numbers are never accepted.
    """
    path = entry_path(kind, key, ".json")
    try:
        if not path.is_file():
            return None
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        _bad_entry(path, f"unreadable: {_reason(exc)}")
        return None
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except ValueError as exc:
        _bad_entry(path, f"not valid JSON: {_reason(exc)}")
        return None
    if not isinstance(doc, dict) or "data" not in doc:
        why = "not a cache entry"
    elif str(doc.get("key")) != key:
        why = f"made for key {doc.get('key')!s}, not {key}"
    elif doc.get("schema") != SCHEMA:
        why = f"schema {doc.get('schema')!s}, not {SCHEMA}"
    else:
        why = check(doc["data"]) if check is not None else None
    if why is not None:
        _bad_entry(path, why)
        return None
    return doc["data"]


def _reject_constant(name: str):
    raise ValueError(f"non-finite number {name}")


def write_json(kind: str, key: str, data: Any) -> Path | None:
    """Store a JSON entry atomically (finite numbers only); its path, or
    ``None`` when the cache cannot take it (one warning)."""
    from .errors import BadInputError
    from .outputs.files import atomic_write

    folder = _writable_folder(kind)
    if folder is None:
        return None
    path = folder / f"{key}.json"
    try:
        text = json.dumps({"key": key, "schema": SCHEMA, "data": data}, allow_nan=False)
    except (TypeError, ValueError) as exc:  # NaN or a foreign type: not worth keeping
        _warn(f"not caching {path}: {_reason(exc)}")
        return None
    try:
        return atomic_write(path, text)
    except (OSError, BadInputError) as exc:
        _give_up(path, exc)
        return None


def finite_number(value: Any) -> bool:
    """A JSON number (not a bool) that is finite."""
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )
