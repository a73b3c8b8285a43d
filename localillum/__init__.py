"""localillum: classic local illumination validated against Mitsuba 3.

Importing the package points Dr.Jit at a working libLLVM (see
:mod:`localillum._llvm`) and does nothing else: no variant is chosen and
nothing is rendered. Choose a variant with :func:`localillum.variant.set_variant`.
"""

from __future__ import annotations

from ._llvm import configure_libllvm as _configure_libllvm

__version__ = "0.1.0"
__all__ = ["__version__", "LIBLLVM_PATH"]

#: The libLLVM Dr.Jit uses (None when only CUDA variants can run).
LIBLLVM_PATH = _configure_libllvm()
