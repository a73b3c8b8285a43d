"""Find a libLLVM that Dr.Jit's LLVM backend can use.

Dr.Jit loads ``libLLVM`` at run time and reads ``DRJIT_LIBLLVM_PATH``
*when it is imported*. LLVM 14 and 15 (Debian 12's default) crash its JIT
(``LLVM ERROR: Cannot select ... fminimum``); LLVM 16 and newer work. This
module is imported by :mod:`localillum` before anything imports drjit: when
the variable is unset it points it at the newest ``libLLVM`` >= 16 found on
the usual Linux paths.
"""

from __future__ import annotations

import glob
import os
import re
import sys
import warnings
from pathlib import Path

from .errors import LLVMNotFoundError

__all__ = ["MIN_LLVM_MAJOR", "find_libllvm", "configure_libllvm", "llvm_major"]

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


def _cuda_driver_present() -> bool:
    dirs = ("/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/cuda/lib64")
    return any(glob.glob(os.path.join(d, "libcuda.so*")) for d in dirs)


def configure_libllvm() -> str | None:
    """Set ``DRJIT_LIBLLVM_PATH`` when it is unset; return the path used.

    A value the user set is kept. When no usable libLLVM exists the error is
    raised, unless a CUDA driver is present (then only the ``cuda_*``
    variants work and choosing an ``llvm_*`` variant raises it later).
    """
    current = os.environ.get("DRJIT_LIBLLVM_PATH")
    if current:
        return current
    try:
        path = find_libllvm()
    except LLVMNotFoundError:
        if _cuda_driver_present():
            return None
        raise
    if "drjit" in sys.modules:
        warnings.warn(
            "drjit was imported before localillum; DRJIT_LIBLLVM_PATH is set "
            f"to {path} but may be read too late. Import localillum first.",
            stacklevel=3,
        )
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path
