"""File safety: atomic writes, temporary files and the disk-space check.

Every file localillum writes (EXRs, PNG previews, reports, cache entries,
batch summaries) goes through :func:`atomic_output`: the data goes to a
hidden temporary file in the destination directory (a name only localillum
makes, :data:`TEMPORARY_NAME`), is flushed to disk and then renamed over the
final path, so that a crash, an error or an interrupt leaves either the
previous file or no file, never a partial one (docs/design.md §6). The
command line's signal handler removes the temporaries still open
(:func:`remove_temporaries`); a batch removes the ones a killed run left
(only names matching :data:`TEMPORARY_NAME`).

Before a long render, :func:`check_disk` refuses an output that cannot fit in
its folder's free space, with the same ``ENOSPC`` error the write would raise.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO, Protocol

from localillum.errors import BadInputError

__all__ = [
    "TEMPORARY_NAME",
    "TEMPORARY_SUFFIX",
    "DiskSpaceError",
    "atomic_output",
    "atomic_write",
    "check_disk",
    "check_output_name",
    "format_bytes",
    "name_max",
    "remove_temporaries",
    "temporary_name",
]

#: suffix of every temporary file :func:`atomic_output` makes; a batch removes
#: only files named as :data:`TEMPORARY_NAME` (nobody else's ``.*.tmp``)
TEMPORARY_SUFFIX = ".localillum-tmp"
#: ``.<name, shortened>.<12 hex digits>.localillum-tmp``
TEMPORARY_NAME = re.compile(r"^\..*\.[0-9a-f]{12}" + re.escape(TEMPORARY_SUFFIX) + r"$", re.S)
#: longest file name [bytes] when the file system does not say (POSIX NAME_MAX)
_NAME_MAX = 255
#: errors of creating a file in the output folder that mean the path is bad input
_BAD_PATH_ERRNOS = frozenset(
    {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENAMETOOLONG, errno.ENOENT, errno.ENOTDIR}
)

# Temporary files open now (absolute paths). The command line's signal handler
# removes them (remove_temporaries) before the process ends; the lock keeps a
# temporary from being created while they are removed.
_LIVE: set[str] = set()
_LIVE_LOCK = threading.Lock()


def name_max(directory: str | os.PathLike[str]) -> int:
    """Longest file name [bytes] the file system of ``directory`` allows."""
    try:
        return int(os.pathconf(directory, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):  # no pathconf (Windows) or not a folder
        return _NAME_MAX


def check_output_name(path: str | os.PathLike[str]) -> Path:
    """Reject a file name longer than its file system allows (bad input, before any work).

    Raises
    ------
    BadInputError
        The name of ``path`` is longer than ``NAME_MAX`` bytes.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    limit = name_max(parent if parent.is_dir() else ".")
    size = len(os.fsencode(path.name))
    if size > limit:
        raise BadInputError(
            f"Cannot write {path}: the file name is {size} bytes long, more than the"
            f" {limit} its file system allows."
        )
    return path


def temporary_name(name: str, limit: int = _NAME_MAX) -> str:
    """A fresh temporary name for ``name``: ``.<name>.<12 hex>.localillum-tmp``.

    ``name`` is shortened (by its bytes) so that the temporary name fits
    ``limit`` bytes whenever ``name`` itself does: a legal output name always
    has a legal temporary name.

    >>> bool(TEMPORARY_NAME.match(temporary_name("a.exr")))
    True
    >>> len(temporary_name("x" * 255 + ".exr").encode()) <= 255
    True
    """
    token = secrets.token_hex(6)
    budget = max(1, limit - len(f"..{token}{TEMPORARY_SUFFIX}"))
    head = os.fsdecode(os.fsencode(name)[:budget])
    return f".{head}.{token}{TEMPORARY_SUFFIX}"


def remove_temporaries(*, final: bool = False) -> int:
    """Remove every temporary file :func:`atomic_output` has open; their count.

    ``final=True`` (the process is about to end, :mod:`localillum.commands`)
    keeps the lock: no further temporary can be created, so none is left.
    """
    locked = _LIVE_LOCK.acquire(timeout=2.0)  # False: a stuck create; remove what we know
    n = 0
    try:
        for tmp in list(_LIVE):
            with contextlib.suppress(OSError):
                os.unlink(tmp)
                n += 1
            _LIVE.discard(tmp)
    finally:
        if locked and not final:
            _LIVE_LOCK.release()
    return n


def _os_error(exc: OSError, path: Path) -> OSError:
    """``exc`` naming the final output ``path`` (a failed write names no file)."""
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Open a binary file that appears at ``path`` only once fully written.

    The data is written to a temporary file in the same directory
    (:func:`temporary_name`), flushed and ``fsync``-ed, then moved onto
    ``path`` with :func:`os.replace` (atomic on POSIX and Windows). If the
    ``with`` body or any of these steps fails, or the command is interrupted
    (SIGINT, SIGTERM: :func:`remove_temporaries`), the temporary file is
    removed, an existing file at ``path`` is left untouched, and the
    exception propagates.

    Parameters
    ----------
    path
        Final output path; its directory must exist and be writable.

    Yields
    ------
    BinaryIO
        The open temporary file.

    Raises
    ------
    BadInputError
        If the directory does not exist or cannot be written, ``path`` is a
        directory or its name is too long.
    OSError
        Writing failed (the disk is full, an I/O error): the error names
        ``path`` (``filename``) and the system's reason (``strerror``).
    """
    path = Path(path)
    parent = path.parent
    if not parent.is_dir():
        raise BadInputError(
            f"Cannot write {path}: the directory {parent} does not exist or is not a directory."
        )
    check_output_name(path)
    if path.is_dir():
        raise BadInputError(f"Cannot write {path}: it is a directory.")
    tmp = os.path.abspath(parent / temporary_name(path.name, name_max(parent)))
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    with _LIVE_LOCK:
        _LIVE.add(tmp)  # before it exists: an interrupt in between leaves nothing behind
        try:
            fd = os.open(tmp, flags, 0o666)  # honours the umask, unlike mkstemp
        except OSError as exc:
            _LIVE.discard(tmp)
            if exc.errno in _BAD_PATH_ERRNOS:
                raise BadInputError(
                    f"Cannot write {path}: the directory {parent} is not writable ({exc.strerror})."
                ) from exc
            raise _os_error(exc, path) from exc
    try:
        with os.fdopen(fd, "wb") as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise _os_error(exc, path) from exc
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    finally:
        _LIVE.discard(tmp)
    _fsync_directory(parent)


def atomic_write(path: str | os.PathLike[str], data: bytes | str) -> Path:
    """Write ``data`` (``str``: UTF-8) to ``path`` atomically (:func:`atomic_output`)."""
    with atomic_output(path) as file:
        file.write(data.encode("utf-8") if isinstance(data, str) else data)
    return Path(path)


def _fsync_directory(directory: Path) -> None:
    """Persist a rename in ``directory`` (best effort; a no-op on Windows)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def format_bytes(n: float) -> str:
    """``n`` bytes in GB / MB (decimal, as ``df -H``)."""
    return f"{n / 1e9:.2f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"


#: lower bound of an EXR's size as a fraction of its uncompressed size, per
#: codec: render layers compress about 3:1 with ZIP/ZIPS/PIZ (bench), so
#: 1/32 refuses only outputs that cannot fit
_EXR_MIN_RATIO = {"none": 1.0, "zip": 1 / 32, "zips": 1 / 32, "piz": 1 / 32, "dwaa": 1 / 512}


class FrameSize(Protocol):
    """What :func:`check_disk` reads of a frame plan
    (:class:`localillum.renderer.tiles.FramePlan`)."""

    width: int
    height: int
    exr_channels: int

    @property
    def exr_bytes(self) -> int: ...


def check_disk(path: str | os.PathLike, plan: FrameSize, compression: str = "zip") -> None:
    """Refuse, before rendering, an output that cannot fit in its folder's free
    space (free space below :data:`_EXR_MIN_RATIO` of the uncompressed size).

    A full disk is the machine's state, not bad input: this raises the
    ``ENOSPC`` :class:`OSError` the write itself would raise (exit 1, the same
    ``PATH: No space left on device (ENOSPC)`` line), with the estimate after it.
    """
    folder = Path(path).parent if str(Path(path).parent) else Path(".")
    try:
        st = os.statvfs(folder)
    except OSError:
        return  # the write reports the folder's problem
    if st.f_flag & os.ST_RDONLY or st.f_blocks == 0:
        # a read-only mount, or a virtual file system (/proc, /sys: no blocks
        # at all): the user's choice of path, not a full disk
        kind = (
            "a read-only file system"
            if st.f_flag & os.ST_RDONLY
            else "not a writable file system (a virtual one such as /proc or /sys)"
        )
        raise BadInputError(f"{path}: cannot write the output there: {folder} is {kind}")
    free = st.f_bavail * st.f_frsize
    least = plan.exr_bytes * _EXR_MIN_RATIO.get(compression.lower(), 1.0)
    if free < least:
        raise DiskSpaceError(
            path,
            f"the EXR of {plan.width}x{plan.height} ({plan.exr_channels} channels, "
            f"{format_bytes(plan.exr_bytes)} uncompressed) needs about {format_bytes(least)} "
            f"with {compression} compression; {folder} has {format_bytes(free)} free",
        )


class DiskSpaceError(OSError):
    """``ENOSPC`` found before writing; :attr:`detail` says how much was needed."""

    def __init__(self, path: str | os.PathLike, detail: str):
        super().__init__(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        self.detail = detail
