"""Never destroy a user's file: outputs that are inputs, folder ownership, locks.

Three rules every command follows (docs/design.md, issue 21):

1. **An output is never an input of the same run.** :func:`check_not_input`
   compares resolved paths and, for hard links and bind mounts,
   :func:`os.path.samefile`; an output folder must not contain an input either
   (:func:`check_not_inside`). Bad input, exit 2, before any work.
2. **A folder localillum writes into carries a marker of ownership**
   (:data:`OWNER_MARKER`, a small text file naming the command and, for batch
   job folders, the job). localillum removes or empties only folders that
   carry it (:func:`remove_owned_tree`); a folder without it that is in the
   way is bad input (:func:`check_claimable`).
3. **One batch at a time per output folder** (:class:`FolderLock`): an
   ``fcntl.flock`` on :data:`LOCK_NAME` in the folder, which the kernel
   releases when the holder ends in any way (kill -9 included), so a stale lock
   never blocks; the file records the holder's pid, host and start time for
   the second process's message.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import socket
import stat
import time
from collections.abc import Iterable
from pathlib import Path

from ..errors import BadInputError

__all__ = [
    "OWNER_MARKER",
    "LOCK_NAME",
    "same_file",
    "check_not_input",
    "check_not_inside",
    "is_owned",
    "claim",
    "check_claimable",
    "remove_owned_tree",
    "FolderLock",
]

#: the marker of a folder localillum made or claimed (its first line names the owner)
OWNER_MARKER = ".localillum-owned"
#: the lock file of a batch output folder
LOCK_NAME = ".localillum-lock"


def _abs(p: str | os.PathLike) -> Path:
    return Path(os.path.abspath(os.fspath(p)))


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """``a`` and ``b`` name the same file: equal resolved paths (symbolic links
    followed), or the same inode (a hard link, a bind mount)."""
    try:
        if Path(a).resolve() == Path(b).resolve():
            return True
    except (OSError, RuntimeError):  # a symlink loop: compare inodes only
        pass
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def check_not_input(
    output: str | os.PathLike, inputs: Iterable[str | os.PathLike], what: str = "output"
) -> None:
    """Bad input when ``output`` is one of ``inputs`` (it would be overwritten)."""
    for i in inputs:
        if i is None:
            continue
        if same_file(output, i):
            extra = "" if _abs(output) == _abs(i) else f" ({i})"
            raise BadInputError(
                f"{output}: the {what} is an input of this run{extra}; writing it would "
                "destroy the input (choose another output path)"
            )


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
        return True
    except ValueError:
        return False


def check_not_inside(
    folder: str | os.PathLike, inputs: Iterable[str | os.PathLike], what: str
) -> None:
    """Bad input when an input file is ``folder`` or lies inside it (``folder``
    is one localillum would fill or empty)."""
    root = Path(folder).resolve()
    for i in inputs:
        if i is None:
            continue
        p = Path(i).resolve()
        if p == root or _inside(p, root) or same_file(p, root):
            raise BadInputError(
                f"{folder}: {what} would hold or replace the input {i} (choose another output)"
            )


def is_owned(folder: str | os.PathLike) -> bool:
    """``folder`` carries localillum's :data:`OWNER_MARKER` (a regular file)."""
    try:
        return stat.S_ISREG(os.lstat(Path(folder) / OWNER_MARKER).st_mode)
    except OSError:
        return False


def claim(folder: str | os.PathLike, owner: str) -> None:
    """Write the ownership marker into ``folder`` (which exists), unless it
    has one. ``owner``: one line, what made the folder (``batch``, a job id)."""
    if is_owned(folder):
        return
    from .exr import atomic_write

    atomic_write(Path(folder) / OWNER_MARKER, f"localillum {' '.join(owner.split())}\n")


def _empty(folder: Path) -> bool:
    try:
        return not any(os.scandir(folder))
    except OSError:
        return False


def check_claimable(path: str | os.PathLike, what: str) -> None:
    """Bad input when ``path`` exists and localillum may not write there: a
    file (where a folder goes) or a non-empty folder without the marker."""
    p = Path(path)
    if not os.path.lexists(p):
        return
    if p.is_symlink() or not p.is_dir():
        raise BadInputError(f"{path}: {what} exists and is not a folder localillum made")
    if not is_owned(p) and not _empty(p):
        raise BadInputError(
            f"{path}: {what} exists, holds files and was not made by localillum (no "
            f"{OWNER_MARKER}); it is left as it is: move it or choose another output"
        )


def remove_owned_tree(folder: str | os.PathLike, what: str) -> None:
    """Remove ``folder`` when localillum owns it; an empty folder is removed
    too; anything else is bad input (nothing is removed)."""
    p = Path(folder)
    if not os.path.lexists(p):
        return
    check_claimable(p, what)
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)


class FolderLock:
    """An exclusive lock on an output folder for one process (module docs).

    ``with FolderLock(folder, "batch"):`` — the second process gets a
    :class:`~localillum.errors.BadInputError` naming the holder (exit 2).
    """

    def __init__(self, folder: str | os.PathLike, command: str) -> None:
        self.folder = Path(folder)
        self.command = command
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> None:
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = _read_holder(fd)
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise BadInputError(
                    f"{self.folder}: in use by another localillum {self.command} ({holder}); "
                    "wait for it to end or choose another output folder"
                ) from None
            raise
        # ours now: a holder that died left its line, replaced here
        line = (
            f"pid {os.getpid()} on {socket.gethostname()} since "
            f"{time.strftime('%Y-%m-%d %H:%M:%S')}\n"
        )
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, line.encode(), 0)
        except OSError as e:  # a full disk: the lock file's path in the message
            os.close(fd)
            raise OSError(e.errno, e.strerror, str(self.path)) from None
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        import fcntl

        with contextlib.suppress(OSError):
            os.ftruncate(self._fd, 0)
        with contextlib.suppress(OSError):
            fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    return text or "holder unknown"
