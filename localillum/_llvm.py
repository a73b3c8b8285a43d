"""Find a libLLVM that Dr.Jit's LLVM backend can use.

Dr.Jit loads ``libLLVM`` at run time and reads ``DRJIT_LIBLLVM_PATH``
*when it is imported*. LLVM 14 and 15 (Debian 12's default) crash its JIT
(``LLVM ERROR: Cannot select ... fminimum``); LLVM 16 and newer work. This
module is imported by :mod:`localillum` before anything imports drjit: when
the variable is unset it points it at the newest ``libLLVM`` >= 16 found on
the usual Linux paths; a value the user set is checked first (its version
from the file name, else ``LLVMGetVersion``) and, when it cannot work,
reported in one line naming the fix instead of an LLVM abort.
"""

from __future__ import annotations

import glob
import os
import re
import sys
import warnings
from pathlib import Path

from .errors import LLVMNotFoundError

__all__ = [
    "MIN_LLVM_MAJOR",
    "find_libllvm",
    "configure_libllvm",
    "check_user_libllvm",
    "libllvm_problem",
    "library_major",
    "llvm_major",
]

#: Oldest LLVM major version whose JIT Dr.Jit 1.5 can use.
MIN_LLVM_MAJOR = 16

SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/usr/lib/llvm-*/lib",
    "/usr/local/opt/llvm/lib",
    "/opt/homebrew/opt/llvm/lib",
)

_PATTERNS = ("libLLVM-*.so*", "libLLVM.so.*", "libLLVM.so", "libLLVM*.dylib")
_FIX = (
    "install LLVM >= 16 (Debian/Ubuntu: 'apt-get install libllvm19') or set "
    "DRJIT_LIBLLVM_PATH to a libLLVM-<version>.so with version >= 16"
)


def llvm_major(path: str | os.PathLike) -> int | None:
    """Major LLVM version encoded in a library path, or ``None``.

    Recognises ``libLLVM-19.so``, ``libLLVM-14.0.6.so.1``, ``libLLVM.so.19.1``
    and ``/usr/lib/llvm-19/lib/libLLVM.so``.

    >>> llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    19
    >>> llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    19
    """
    p = Path(path)
    m = re.match(r"libLLVM-(\d+)", p.name) or re.match(r"libLLVM\.so\.(\d+)", p.name)
    if m is None:
        m = re.search(r"llvm-(\d+)", str(p.parent))
    return int(m.group(1)) if m else None


def _candidates(dirs: tuple[str, ...]) -> list[tuple[int, str]]:
    found: dict[str, tuple[int, str]] = {}
    for pattern_dir in dirs:
        for d in glob.glob(pattern_dir):
            for pattern in _PATTERNS:
                for f in glob.glob(os.path.join(d, pattern)):
                    major = llvm_major(f)
                    if major is not None and os.path.isfile(f):
                        found.setdefault(os.path.realpath(f), (major, f))
    return sorted(found.values(), key=lambda mf: (mf[0], -len(mf[1])))


def find_libllvm(dirs: tuple[str, ...] = SEARCH_DIRS) -> str:
    """Path of the newest ``libLLVM`` with major version >= 16.

    Raises
    ------
    LLVMNotFoundError
        One sentence naming what was found and the fix.
    """
    cands = _candidates(dirs)
    good = [c for c in cands if c[0] >= MIN_LLVM_MAJOR]
    if good:
        return good[-1][1]
    if cands:
        old = ", ".join(sorted({f"LLVM {m} ({f})" for m, f in cands}))
        raise LLVMNotFoundError(f"only {old} found, which crash Dr.Jit's JIT; {_FIX}")
    raise LLVMNotFoundError(f"no libLLVM found in {', '.join(dirs)}; {_FIX}")


def library_major(path: str | os.PathLike) -> int | None:
    """Major LLVM version of the library at ``path``: from its name (or the
    name it links to), else asked of the library itself.

    ``LLVMGetVersion`` exists in LLVM's C API from LLVM 16 on: a libLLVM
    without it is 15 or older and gives ``MIN_LLVM_MAJOR - 1``. ``None``:
    not a loadable libLLVM.
    """
    major = llvm_major(path)
    if major is None:
        major = llvm_major(os.path.realpath(path))
    if major is not None:
        return major
    import ctypes

    try:
        lib = ctypes.CDLL(os.fspath(path), mode=getattr(os, "RTLD_LOCAL", 0))
    except OSError:
        return None
    get_version = getattr(lib, "LLVMGetVersion", None)
    if get_version is None:
        return MIN_LLVM_MAJOR - 1 if hasattr(lib, "LLVMContextCreate") else None
    parts = [ctypes.c_uint(0) for _ in range(3)]
    get_version(*(ctypes.byref(p) for p in parts))
    return int(parts[0].value)


def check_user_libllvm(path: str, dirs: tuple[str, ...] = SEARCH_DIRS) -> str | None:
    """What is wrong with a ``DRJIT_LIBLLVM_PATH`` the user set (one sentence
    naming the fix), or ``None`` when it is a libLLVM >= 16."""
    if not os.path.isfile(path):
        what = "does not exist" if not os.path.exists(path) else "is not a file"
        return f"DRJIT_LIBLLVM_PATH={path} {what}; {_fix_for_user(dirs)}"
    major = library_major(path)
    if major is None:
        return f"DRJIT_LIBLLVM_PATH={path} is not a libLLVM; {_fix_for_user(dirs)}"
    if major < MIN_LLVM_MAJOR:
        named = llvm_major(path) is not None or llvm_major(os.path.realpath(path)) is not None
        version = f"LLVM {major}" if named else f"LLVM {major} or older (no LLVMGetVersion)"
        return (
            f"DRJIT_LIBLLVM_PATH={path} is {version}, which crashes Dr.Jit's JIT "
            f"(LLVM >= {MIN_LLVM_MAJOR} needed); {_fix_for_user(dirs)}"
        )
    return None


def _fix_for_user(dirs: tuple[str, ...]) -> str:
    try:
        good = find_libllvm(dirs)
    except LLVMNotFoundError:
        return _FIX
    return (
        f"unset DRJIT_LIBLLVM_PATH (localillum then uses {good}) or set it to a "
        f"libLLVM-<version>.so with version >= {MIN_LLVM_MAJOR}"
    )


#: why the ``llvm_*`` variants cannot run (one sentence naming the fix), or None
_PROBLEM: str | None = None


def libllvm_problem() -> str | None:
    """Why Dr.Jit's LLVM backend cannot be used (one line naming the fix), or
    ``None``; :func:`localillum.variant.set_variant` raises it for ``llvm_*``."""
    return _PROBLEM


def configure_libllvm() -> str | None:
    """Point ``DRJIT_LIBLLVM_PATH`` at a working libLLVM; return the path used.

    Runs when :mod:`localillum` is imported, before drjit is (drjit loads the
    library when it is imported). Never raises: what is wrong is kept for
    :func:`libllvm_problem` (``set_variant`` reports it for the ``llvm_*``
    variants; the ``cuda_*`` ones do not need LLVM).

    - Unset: the newest libLLVM >= 16 on the usual paths.
    - Set by the user to a libLLVM >= 16: kept.
    - Set to something that cannot work (missing, not a libLLVM, LLVM <= 15,
      which aborts in the JIT): a problem naming the fix; a working libLLVM,
      when there is one, goes into the variable for this process so that
      drjit never loads the bad one (LLVM 14 and a missing file make it
      print, LLVM 15 crashes the first kernel).
    """
    global _PROBLEM
    current = os.environ.get("DRJIT_LIBLLVM_PATH")
    if current:
        _PROBLEM = check_user_libllvm(current)
        if _PROBLEM is None:
            return current
    try:
        path = find_libllvm()
    except LLVMNotFoundError as e:
        if _PROBLEM is None:
            _PROBLEM = str(e)
        return None
    if "drjit" in sys.modules:
        warnings.warn(
            "drjit was imported before localillum; DRJIT_LIBLLVM_PATH is set "
            f"to {path} but may be read too late. Import localillum first.",
            stacklevel=3,
        )
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return None if _PROBLEM is not None else path
