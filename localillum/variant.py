"""Choose the Mitsuba / Dr.Jit variant (only the CLI and tests call this)."""

from __future__ import annotations

import os

from .errors import BadInputError, LLVMNotFoundError

__all__ = ["DEFAULT_VARIANT", "SUPPORTED_VARIANTS", "set_variant", "current_variant"]

DEFAULT_VARIANT = "llvm_ad_rgb"
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb")


def set_variant(name: str | None = None) -> str:
    """Set the Mitsuba variant and register localillum's plugins.

    Parameters
    ----------
    name
        ``llvm_ad_rgb`` (default, CPU), ``cuda_ad_rgb`` (NVIDIA GPU) or
        ``scalar_rgb`` (plugins only). ``None`` reads ``LOCALILLUM_VARIANT``.

    Raises
    ------
    BadInputError
        The variant is unknown or cannot run on this machine.
    """
    import drjit as dr
    import mitsuba as mi

    name = name or os.environ.get("LOCALILLUM_VARIANT") or DEFAULT_VARIANT
    if name not in SUPPORTED_VARIANTS:
        raise BadInputError(
            f"variant {name!r} is not supported; choose one of {', '.join(SUPPORTED_VARIANTS)}"
        )
    if name not in mi.variants():
        raise BadInputError(f"variant {name!r} is not in this Mitsuba build ({mi.__version__})")
    if name.startswith("llvm") and not os.environ.get("DRJIT_LIBLLVM_PATH"):
        from ._llvm import find_libllvm

        try:
            find_libllvm()
        except LLVMNotFoundError as e:
            raise BadInputError(f"variant {name!r} needs LLVM: {e}") from None
    if name.startswith("cuda") and not dr.has_backend(dr.JitBackend.CUDA):
        raise BadInputError(
            f"variant {name!r} is unavailable: no CUDA device or driver found; "
            f"use --variant {DEFAULT_VARIANT}"
        )
    if name.startswith("llvm") and not dr.has_backend(dr.JitBackend.LLVM):
        raise BadInputError(
            f"variant {name!r} is unavailable: Dr.Jit could not load libLLVM "
            f"({os.environ.get('DRJIT_LIBLLVM_PATH')}); install libllvm19"
        )
    if mi.variant() != name:
        mi.set_variant(name)
    try:
        from .scene import plugins
    except ImportError:  # pragma: no cover - plugins land with the render issue
        plugins = None
    if plugins is not None:
        plugins.register()
    return name


def current_variant() -> str | None:
    """The active Mitsuba variant, or ``None``."""
    import mitsuba as mi

    return mi.variant()
