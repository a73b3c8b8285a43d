"""Choose the Mitsuba / Dr.Jit variant (only the CLI and tests call this).

Variant selection knows nothing of the layers above it: what must happen
once a variant is set (the scene layer registers its Mitsuba plugins) is a
callback installed with :func:`on_variant_set` (``localillum/__init__.py``
installs :func:`localillum.scene.plugins.register`, so every
:func:`set_variant` registers the plugins).

:data:`SUPPORTED_VARIANTS` are the variants every command works in end to
end (render, reference, validate, batch, bench). ``scalar_rgb`` registers the
plugins for Mitsuba's own scalar renders (:data:`PLUGIN_VARIANTS`,
``set_variant(..., plugins_only=True)``) but cannot run localillum's
vectorized kernels, so the command line does not offer it.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from .errors import BadInputError, LLVMNotFoundError

__all__ = [
    "DEFAULT_VARIANT",
    "SUPPORTED_VARIANTS",
    "PLUGIN_VARIANTS",
    "set_variant",
    "on_variant_set",
    "MIN_KERNEL_THREADS",
    "ensure_kernel_threads",
]

#: the fewest Dr.Jit threads localillum runs LLVM kernels with (see
#: :func:`ensure_kernel_threads`)
MIN_KERNEL_THREADS = 2

DEFAULT_VARIANT = "llvm_ad_rgb"
#: variants localillum renders, references and validates in (the ``--variant`` choices)
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")
#: variants the plugins register in (Mitsuba's own renders of them)
PLUGIN_VARIANTS = SUPPORTED_VARIANTS + ("scalar_rgb",)

#: callables run, in order, after every :func:`set_variant` (with the variant's name)
_ON_SET: list[Callable[[str], None]] = []


def on_variant_set(callback: Callable[[str], None]) -> Callable[[str], None]:
    """Run ``callback(variant)`` after every :func:`set_variant` (once per callback)."""
    if callback not in _ON_SET:
        _ON_SET.append(callback)
    return callback


def set_variant(name: str | None = None, *, plugins_only: bool = False) -> str:
    """Set the Mitsuba variant and run the :func:`on_variant_set` callbacks
    (localillum's plugins are registered by one).

    Parameters
    ----------
    name
        ``llvm_ad_rgb`` (default, CPU) or ``cuda_ad_rgb`` (NVIDIA GPU).
        ``None`` reads ``LOCALILLUM_VARIANT``.
    plugins_only
        Also accept ``scalar_rgb`` (:data:`PLUGIN_VARIANTS`): the plugins
        for Mitsuba's own scalar renders, not localillum's kernels.

    Raises
    ------
    BadInputError
        The variant is unknown or cannot run on this machine.
    LLVMNotFoundError
        An ``llvm_*`` variant without a usable libLLVM (one line naming the fix).
    """
    import drjit as dr
    import mitsuba as mi

    name = name or os.environ.get("LOCALILLUM_VARIANT") or DEFAULT_VARIANT
    allowed = PLUGIN_VARIANTS if plugins_only else SUPPORTED_VARIANTS
    if name not in allowed:
        raise BadInputError(
            f"variant {name!r} is not supported; choose one of {', '.join(allowed)}"
        )
    if name not in mi.variants():
        raise BadInputError(f"variant {name!r} is not in this Mitsuba build ({mi.__version__})")
    if name.startswith("llvm"):
        from ._llvm import libllvm_problem

        problem = libllvm_problem()
        if problem is not None:
            raise LLVMNotFoundError(f"variant {name!r} needs LLVM: {problem}")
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
    for callback in _ON_SET:
        callback(name)
    ensure_kernel_threads()
    return name


def ensure_kernel_threads() -> None:
    """Run every LLVM kernel on Dr.Jit's worker threads (results that do not
    depend on the core count).

    Dr.Jit's workers compute with denormals flushed to zero (FTZ and DAZ set),
    but with a thread count of 1 — the default on a one-core machine or under
    ``taskset -c 0`` — the calling thread runs the kernels itself, with IEEE
    denormals: ``1e-20 * 1e-20`` is ``1e-40`` there and ``0`` on the workers,
    and a denormal times a bright light is a visible value. So a thread count
    under :data:`MIN_KERNEL_THREADS` is raised to it (an idle thread costs
    nothing on one core); renders and references check again before they run,
    in case a caller lowered it.
    """
    import drjit as dr
    import mitsuba as mi

    variant = mi.variant() or ""
    if variant.startswith("llvm") and dr.thread_count() < MIN_KERNEL_THREADS:
        dr.set_thread_count(MIN_KERNEL_THREADS)
